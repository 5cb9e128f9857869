// Phase comparison (paper Fig. 5): one cloud lit through Rayleigh (eq. 9), Fan 2014's improved
// function (eq. 12, g = 0.3) and Henyey-Greenstein (eq. 10, g = 0.5), side by side. The camera
// looks roughly toward the sun so the forward peak shows.
import "lib/weather" as weather;

let which = param("phase", "fan2014");
compare("phase", ["rayleigh", "fan2014", "henyey-greenstein"]);

grid(128, 128, 64);
bbox(-1.0, -1.0, 0.0, 1.0, 1.0, 1.0);
seed(param("seed", 3));
rule("fan2014", #{ extinction: false });
extinction_mode("remove");
warmup(48);
weather::cumulus([0.0, 0.0, 0.32], [0.5, 0.42, 0.2]);

kernel("gaussian", #{ radius: 2, sigma: 1.2 });
if which == "rayleigh" { phase("rayleigh"); }
else if which == "fan2014" { phase("fan2014", #{ g: 0.3 }); }
else { phase(which, #{ g: 0.5 }); }
light("mfs");
medium(#{ sigma_t: 40.0, albedo: 0.98 });
sun(#{ dir: [0.25, 0.8, 0.55], irradiance: 3.0 });   // behind the cloud, above it
ambient(0.2);
camera(#{ origin: [0.0, -3.2, 0.8], target: [0.0, 0.0, 0.4], fov: 36.0 });
resolution(320, 240);
output("out/phase_comparison.png");
