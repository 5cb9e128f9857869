// Common cloud scene (paper Table 2, second column): a handful of cumulus clouds of different
// sizes over a 192×192×64 grid, with a slow orbit of the camera.
import "lib/weather" as weather;
import "lib/looks" as looks;

grid(192, 192, 64);
bbox(-1.5, -1.5, 0.0, 1.5, 1.5, 1.0);
seed(param("seed", 11));
rule("fan2014", #{ extinction: false });
extinction_mode("remove");
automaton_rate(12.0);
warmup(48);

weather::cumulus([-0.6, 0.3, 0.3], [0.45, 0.38, 0.18]);
weather::cumulus([0.55, -0.2, 0.33], [0.5, 0.4, 0.2]);
weather::cumulus([0.1, 0.8, 0.28], [0.3, 0.28, 0.14], 0.8);
weather::cumulus([-0.2, -0.7, 0.25], [0.28, 0.25, 0.12], 0.7);
background_extinction(0.002);           // erode stray cells far from the sources

kernel("gaussian", #{ radius: 2, sigma: 1.2 });
phase("fan2014", #{ g: 0.3 });
light(param("light_model", "escape"));     // --set light_model=mfs for the paper's Harris forward scattering
medium(#{ sigma_t: 35.0, albedo: 0.98 });
looks::daylight();

orbit(#{ center: [0.0, 0.0, 0.3], radius: 4.0, height: 1.2, period: 60.0, fov: 40.0 });
resolution(480, 270);
frame_rate(4.0);
frames(param("frames", 4));
output("out/common_scene/frame_####.png");
