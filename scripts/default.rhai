// The default scene (`nimbus` with no arguments, or `nimbus render` without a script): a
// cumulus with a turret, grown by the paper's automaton (eq. 6) and lit by the `escape`
// multiple-scattering model (the default), which is much closer to the reference path tracer
// than Harris's forward scattering (`mfs`, used by the paper-reproduction scripts): about 9 %
// against 70 % error on the Mitsuba check.
import "lib/weather" as weather;
import "lib/looks" as looks;

grid(128, 128, 64);
bbox(-1.0, -1.0, 0.0, 1.0, 1.0, 1.0);
seed(7);
rule("fan2014", #{ extinction: false });
extinction_mode("remove");
automaton_rate(12.0);
warmup(60);

weather::cumulus([0.0, 0.0, 0.32], [0.5, 0.42, 0.2]);
weather::cumulus([0.12, 0.05, 0.5], [0.28, 0.25, 0.18], 0.8);

kernel("gaussian", #{ radius: 1, sigma: 0.7 });
phase("fan2014", #{ g: 0.3 });
light("escape");
medium(#{ sigma_t: 40.0, albedo: 0.98 });
looks::daylight();

camera(#{ origin: [0.0, -2.2, 0.5], target: [0.0, 0.0, 0.45], fov: 38.0 });
resolution(640, 360);
output("out/nimbus.png");
