// Single vs multiple forward scattering (paper Fig. 10): the same cloud lit by single
// scattering (Dobashi 2000), Harris's multiple forward scattering with the improved phase
// function, and a multiple-scattering approximation beyond the paper (escape), side by side.
import "lib/weather" as weather;
import "lib/looks" as looks;

let model = param("light", "mfs");
compare("light", ["single", "mfs", "escape"]);

grid(128, 128, 64);
bbox(-1.0, -1.0, 0.0, 1.0, 1.0, 1.0);
seed(param("seed", 3));
rule("fan2014", #{ extinction: false });
extinction_mode("remove");
warmup(48);
weather::cumulus([0.0, 0.0, 0.32], [0.5, 0.42, 0.2]);

kernel("gaussian", #{ radius: 2, sigma: 1.2 });
phase("fan2014", #{ g: 0.3 });
light(model);
medium(#{ sigma_t: 40.0, albedo: 0.98 });
looks::daylight();
camera(#{ origin: [0.0, -3.2, 0.9], target: [0.0, 0.0, 0.4], fov: 36.0 });
resolution(320, 240);
output("out/scattering_comparison.png");
