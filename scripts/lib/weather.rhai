// Weather recipes: functions that add forcing for common cloud types, in world units.
// Use them with `import "lib/weather" as weather;` then e.g. `weather::cumulus([0, 0, 0.4], [0.4, 0.4, 0.2]);`

/// A cumulus: vapour and activation likely near the centre of an ellipsoid, extinction likely
/// toward its rim and in a shell around it (Dobashi 2000, LuckyCloud's strengths).
fn cumulus(center, radii) {
    cloud_source(#{ center: center, radii: radii, humidity: 0.05, activation: 0.002, extinction: 0.05 });
}

/// A cumulus with a strength multiplier on supply (1 = cumulus()).
fn cumulus(center, radii, strength) {
    cloud_source(#{
        center: center,
        radii: radii,
        humidity: min(0.05 * strength, 1.0),
        activation: min(0.002 * strength, 1.0),
        extinction: 0.05,
    });
}

/// A cloud that grows until `peak` seconds, then dissipates until `end`: supply stops at the peak
/// and a background extinction rises linearly after it.
fn grow_then_fade(center, radii, peak, end) {
    cloud_source(#{
        center: center,
        radii: radii,
        humidity: |t| if t < peak { 0.06 } else { 0.0 },
        activation: |t| if t < peak { 0.003 } else { 0.0 },
        extinction: 0.04,
    });
    background_extinction(|t| if t < peak { 0.0 } else { min(0.06 * (t - peak) / (end - peak), 0.06) });
}

/// `n` cumulus clouds scattered over the box [x0, x1] × [y0, y1] at height z, radii between
/// r_min and r_max, from a small deterministic generator seeded by `seed`.
fn scattered(n, seed, x0, x1, y0, y1, z, r_min, r_max) {
    let s = seed * 7919 + 17;
    let next = |s| (s * 1103515245 + 12345) % 2147483648;
    for i in 0..n {
        s = next.call(s); let u = s / 2147483648.0;
        s = next.call(s); let v = s / 2147483648.0;
        s = next.call(s); let w = s / 2147483648.0;
        let r = r_min + (r_max - r_min) * w;
        cumulus([x0 + (x1 - x0) * u, y0 + (y1 - y0) * v, z], [r, r, 0.55 * r]);
    }
}
