// A fly-through: the camera approaches a cloud, enters it (a camera inside the volume is
// valid) and comes out on the far side, along a smooth Catmull-Rom camera path.
import "lib/weather" as weather;
import "lib/looks" as looks;

grid(128, 128, 64);
bbox(-1.0, -1.0, 0.0, 1.0, 1.0, 1.0);
seed(param("seed", 2));
rule("fan2014", #{ extinction: false });
extinction_mode("remove");
warmup(48);
automaton_rate(12.0);
weather::cumulus([0.0, 0.0, 0.35], [0.5, 0.45, 0.22]);

kernel("gaussian", #{ radius: 2, sigma: 1.2 });
phase("fan2014", #{ g: 0.3 });
light(param("light_model", "escape"));     // --set light_model=mfs for the paper's Harris forward scattering
medium(#{ sigma_t: 30.0, albedo: 0.98 });
looks::daylight();

camera_path([
    #{ t: 0.0, origin: [0.0, -3.0, 0.45], target: [0.0, 0.0, 0.35], fov: 40.0 },
    #{ t: 2.0, origin: [0.0, -1.2, 0.4],  target: [0.0, 1.0, 0.35], fov: 50.0 },
    #{ t: 3.0, origin: [0.0, 0.0, 0.35],  target: [0.0, 2.0, 0.35], fov: 60.0 },
    #{ t: 4.0, origin: [0.0, 1.4, 0.45],  target: [0.0, 3.0, 0.4],  fov: 50.0 },
]);
resolution(400, 225);
frame_rate(2.0);
frames(param("frames", 9));
output("out/flythrough/frame_####.png");
