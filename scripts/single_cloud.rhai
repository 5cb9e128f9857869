// Single cloud (paper Table 2, first column): one cumulus on a 128×128×64 grid, growing for a
// few seconds while the camera holds still. Render: nimbus render scripts/single_cloud.rhai
import "lib/weather" as weather;
import "lib/looks" as looks;

let n = param("grid", 128);             // cells along x and y; z gets half
grid(n, n, n / 2);
bbox(-1.0, -1.0, 0.0, 1.0, 1.0, 1.0);   // world units: a 2 × 2 × 1 box, z up
seed(param("seed", 3));

// Fan 2014's rule (eq. 6); extinction comes from the forcing, which removes cloud directly.
rule("fan2014", #{ extinction: false });
extinction_mode("remove");
automaton_rate(12.0);                   // automaton steps per second of scene time
warmup(48);                             // steps before frame 0, so the cloud already exists

weather::cumulus([0.0, 0.0, 0.32], [0.5, 0.42, 0.2]);
weather::cumulus([0.12, 0.05, 0.5], [0.28, 0.25, 0.18], 0.8);   // a turret on top

kernel("gaussian", #{ radius: 2, sigma: 1.2 });
phase("fan2014", #{ g: 0.3 });          // the paper's improved phase function (eq. 12)
light(param("light_model", "escape"));     // --set light_model=mfs for the paper's Harris forward scattering
medium(#{ sigma_t: 40.0, albedo: 0.98 });
looks::daylight();

camera(#{ origin: [0.0, -3.2, 0.9], target: [0.0, 0.0, 0.4], fov: 36.0 });
resolution(480, 270);
frame_rate(6.0);
frames(param("frames", 6));
output("out/single_cloud/frame_####.png");
