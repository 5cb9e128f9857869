// The default scene: one cumulus growing over a few seconds, seen from the side.
import "lib/weather" as weather;
import "lib/looks" as looks;

grid(128, 128, 64);
bbox(-1.0, -1.0, 0.0, 1.0, 1.0, 1.0);
seed(7);
rule("fan2014");
initial(#{ hum: 0.0, act: 0.0 });
automaton_rate(12.0);
warmup(60);

weather::grow_then_fade([0.0, 0.0, 0.35], [0.55, 0.45, 0.25], 100.0, 200.0);

kernel("gaussian", #{ radius: 2, sigma: 1.2 });
phase("henyey-greenstein", #{ g: 0.5 });
medium(#{ sigma_t: 40.0, albedo: 0.98 });
looks::daylight();

camera(#{ origin: [0.0, -3.2, 0.9], target: [0.0, 0.0, 0.35], fov: 36.0 });
resolution(640, 360);
frames(1);
output("out/nimbus.png");
