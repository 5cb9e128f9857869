// Large-scale scene with many clouds (paper Table 2, third column, and Fig. 11): a field of
// cumulus over a wide 256×256×48 grid, lit by a sun from the top left of the picture.
import "lib/weather" as weather;

grid(256, 256, 48);
bbox(-4.0, -4.0, 0.0, 4.0, 4.0, 1.5);
seed(param("seed", 5));
rule("fan2014", #{ extinction: false });
extinction_mode("remove");
automaton_rate(12.0);
warmup(40);

// 24 clouds scattered over the box, radii 0.3–0.7 world units.
weather::scattered(param("clouds", 24), 5, -3.4, 3.4, -3.4, 3.4, 0.45, 0.3, 0.7);
background_extinction(0.002);

kernel("gaussian", #{ radius: 2, sigma: 1.0 });
phase("fan2014", #{ g: 0.3 });
light(param("light_model", "escape"));     // --set light_model=mfs for the paper's Harris forward scattering
medium(#{ sigma_t: 25.0, albedo: 0.98 });

// The camera looks along +y, so image left is −x: the sun is up and to the left (Fig. 11).
sun(#{ dir: [-0.7, -0.15, 0.7], irradiance: 3.0, color: [1.0, 0.97, 0.92] });
ambient(#{ radiance: 0.25, color: [0.55, 0.7, 1.0] });

camera(#{ origin: [0.0, -8.5, 3.2], target: [0.0, 0.0, 0.3], fov: 45.0 });
resolution(640, 360);
frames(1);
output("out/many_clouds.png");
