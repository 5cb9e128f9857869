// Lighting looks. `import "lib/looks" as looks;`

/// Midday: a high sun from the left of a camera looking along +y, a blue-ish sky.
fn daylight() {
    sun(#{ elevation: 40.0, azimuth: 235.0, irradiance: 4.0, color: [1.0, 0.97, 0.92] });
    ambient(#{ radiance: 0.25, color: [0.55, 0.7, 1.0] });
}

/// Late afternoon: a low warm sun and a dimmer sky.
fn evening() {
    sun(#{ elevation: 18.0, azimuth: 200.0, irradiance: 2.5, color: [1.0, 0.75, 0.5] });
    ambient(#{ radiance: 0.15, color: [0.5, 0.6, 0.9] });
}
