// Rule comparison (paper Figs. 6 and 8): the same forcing grown with Dobashi 1998's rule (eq. 5,
// parallel wind) and Fan 2014's rule (eq. 6, convection from below plus wind), side by side.
import "lib/weather" as weather;
import "lib/looks" as looks;

let which = param("rule", "fan2014");
compare("rule", ["dobashi1998", "fan2014"]);

grid(128, 128, 64);
bbox(-1.0, -1.0, 0.0, 1.0, 1.0, 1.0);
seed(param("seed", 6));
rule(which, #{ extinction: false });
extinction_mode("remove");
automaton_rate(12.0);
warmup(36);
// Activation only near the base: the rules decide how the cloud grows from there.
cloud_source(#{ center: [0.0, 0.0, 0.25], radii: [0.55, 0.45, 0.28], humidity: 0.12, activation: 0.0, extinction: 0.01 });
activation_source(#{ center: [0.0, 0.0, 0.12], radii: [0.4, 0.35, 0.08], strength: 0.01 });

kernel("gaussian", #{ radius: 2, sigma: 1.2 });
phase("fan2014", #{ g: 0.3 });
light(param("light_model", "escape"));     // --set light_model=mfs for the paper's Harris forward scattering
medium(#{ sigma_t: 40.0, albedo: 0.98 });
looks::daylight();
camera(#{ origin: [0.0, -3.2, 0.9], target: [0.0, 0.0, 0.4], fov: 36.0 });
resolution(320, 240);
output("out/rule_comparison.png");
