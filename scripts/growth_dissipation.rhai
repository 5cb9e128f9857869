// Growth, then dissipation: a cumulus is fed for 6 s, then its supply stops and a background
// extinction rises until the sky is clear again at 12 s. Frames interpolate between automaton
// steps (temporal blending), so the motion is smooth at any frame rate.
import "lib/weather" as weather;
import "lib/looks" as looks;

grid(128, 128, 64);
bbox(-1.0, -1.0, 0.0, 1.0, 1.0, 1.0);
seed(param("seed", 4));
rule("fan2014", #{ extinction: false });
extinction_mode("remove");
automaton_rate(10.0);

weather::grow_then_fade([0.0, 0.0, 0.35], [0.5, 0.42, 0.22], 6.0, 12.0);

kernel("gaussian", #{ radius: 2, sigma: 1.2 });
blend(true);
phase("fan2014", #{ g: 0.3 });
light(param("light_model", "escape"));     // --set light_model=mfs for the paper's Harris forward scattering
medium(#{ sigma_t: 40.0, albedo: 0.98 });
looks::daylight();

camera(#{ origin: [0.0, -3.2, 0.9], target: [0.0, 0.0, 0.4], fov: 36.0 });
resolution(400, 225);
frame_rate(1.0);
duration(param("seconds", 12.0));
overlays(["frame", "time", "step"]);
output("out/growth_dissipation/frame_####.png");
