// Camera helpers. `import "lib/cameras" as cams;`

/// A fixed camera `distance` away from `target`, at `elevation` degrees above the horizon and
/// `azimuth` degrees around z (0 = looking from +x, 270 = from −y).
fn looking_at(target, distance, elevation, azimuth, fov) {
    let e = elevation.to_float() * PI() / 180.0;
    let a = azimuth.to_float() * PI() / 180.0;
    let origin = [
        target[0] + distance * e.cos() * a.cos(),
        target[1] + distance * e.cos() * a.sin(),
        target[2] + distance * e.sin(),
    ];
    camera(#{ origin: origin, target: target, up: [0.0, 0.0, 1.0], fov: fov });
}
