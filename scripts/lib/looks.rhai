// Lighting looks. `import "lib/looks" as looks;`
// The physical settings (sun, ambient sky) follow the conventions; the gradient background and
// exposure only change how PNG frames look.

/// Midday: a sun high on the left of a camera looking along +y, a blue sky behind the clouds.
fn daylight() {
    sun(#{ elevation: 30.0, azimuth: 215.0, irradiance: 5.0, color: [1.0, 0.96, 0.9] });
    ambient(#{ radiance: 0.35, color: [0.55, 0.7, 1.0] });
    background(#{ sky: "gradient", zenith: [0.04, 0.1, 0.3], horizon: [0.22, 0.3, 0.42] });
    exposure(1.6);
}

/// Late afternoon: a low warm sun and a dimmer sky.
fn evening() {
    sun(#{ elevation: 15.0, azimuth: 215.0, irradiance: 4.0, color: [1.0, 0.72, 0.45] });
    ambient(#{ radiance: 0.2, color: [0.5, 0.6, 0.9] });
    background(#{ sky: "gradient", zenith: [0.1, 0.16, 0.4], horizon: [0.85, 0.6, 0.45] });
    exposure(1.6);
}
