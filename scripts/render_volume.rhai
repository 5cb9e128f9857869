// render_volume.rhai: render an imported density volume, every setting a --set parameter, in
// the units and conventions of docs (../shared/reference/conventions.md): sun_dir points from the
// scene toward the sun, sun_irradiance is the irradiance across the beam, ambient a constant sky
// radiance, fov the vertical full angle in degrees. Vectors are written x,y,z. The bounding box
// comes from the .vol header. `out` is a file path; its extension (.exr or .png) picks the format.
//
//   nimbus render scripts/render_volume.rhai --set volume=cloud.vol --set sigma_t=18 \
//       --set renderer=path --set spp=256 --set light_model=single --set out=single.exr
//
// With renderer=path, light_model=single selects the path tracer's single-scattering mode and
// light_model=full (the default) full multiple scattering. With raster or march, light_model
// names the light model (full = the best multiple-scattering approximation, escape).

let volume = param("volume", "data/cumulus_40x40x32.vol");
let sigma_t = param("sigma_t", 18.0);
let albedo = param("albedo", 0.98);
let phase_name = param("phase", "henyey-greenstein");
let g = param("g", 0.5);
let sun_dir = param("sun_dir", [-0.4, 0.5, 0.77]);
let sun_irradiance = param("sun_irradiance", 2.5);
let ambient_radiance = param("ambient", 0.08);
let origin = param("camera_origin", [2.3, -2.1, 1.2]);
let target = param("camera_target", [0.0, 0.0, 0.5]);
let up = param("camera_up", [0.0, 0.0, 1.0]);
let fov = param("fov", 32.0);
let width = param("width", 96);
let height = param("height", 96);
let renderer_name = param("renderer", "path");
let spp = param("spp", 64);
let light_model = param("light_model", "full");
let out = param("out", "out/render_volume.exr");

load_volume(volume);
medium(#{ sigma_t: sigma_t, albedo: albedo });

// Phase functions with an asymmetry take g; the others take no parameters.
if ["henyey-greenstein", "cornette-shanks", "fan2014"].contains(phase_name) {
    phase(phase_name, #{ g: g });
} else if phase_name == "double-hg" {
    phase(phase_name, #{ g1: g });
} else {
    phase(phase_name);
}

sun(#{ dir: sun_dir, irradiance: sun_irradiance });
ambient(ambient_radiance);
camera(#{ origin: origin, target: target, up: up, fov: fov });
resolution(width, height);

if renderer_name == "path" {
    if !["single", "full"].contains(light_model) {
        throw `with renderer=path, light_model is single or full, not '${light_model}'`;
    }
    renderer("path", #{ spp: spp, mode: light_model });
} else {
    light(if light_model == "full" { "escape" } else { light_model });
    renderer(renderer_name);
}
output(out);
