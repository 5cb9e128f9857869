// Cloud creation under wind (paper Fig. 9): vapour rises from a source low in the grid while a
// wind that strengthens with height shears the growing cloud along +x; parts blown out of the
// source region dissipate.
import "lib/looks" as looks;

grid(160, 96, 64);
bbox(-1.25, -0.75, 0.0, 1.25, 0.75, 1.0);
seed(param("seed", 9));
rule("fan2014", #{ extinction: false });
extinction_mode("remove");
automaton_rate(12.0);

cloud_source(#{ center: [-0.6, 0.0, 0.3], radii: [0.4, 0.35, 0.25], humidity: 0.12, activation: 0.006, extinction: 0.02 });
background_extinction(0.01);             // blown-away cloud thins out
wind(#{
    direction: [1.0, 0.0],
    speed: param("wind", 0.06),          // world units per second at the top of the grid
    profile: |z| z,                      // speed grows linearly with height (z in world units)
});

kernel("gaussian", #{ radius: 2, sigma: 1.2 });
phase("fan2014", #{ g: 0.3 });
light(param("light_model", "escape"));     // --set light_model=mfs for the paper's Harris forward scattering
medium(#{ sigma_t: 40.0, albedo: 0.98 });
looks::daylight();

camera(#{ origin: [0.0, -3.0, 0.7], target: [0.0, 0.0, 0.4], fov: 42.0 });
resolution(480, 270);
frame_rate(0.5);                          // one frame every 2 s: the stages of creation
frames(param("frames", 4));
output("out/wind_creation/frame_####.png");
