use nimbus_render::bench::*;
use nimbus_render::*;
use std::time::Instant;
fn main() {
    let n: usize = std::env::args().nth(1).map(|s| s.parse().unwrap()).unwrap_or(128);
    let (scene, light) = bench_scene(SceneKind::Single, n).unwrap();
    let lit = LitVolume::build(&scene, &light).unwrap();
    let cam = bench_camera(512);
    let b = cam.basis().unwrap();
    let dz = lit.cell.min_element();
    let ce = lit.to_cell(b.origin);
    let bx = lit.occupied.unwrap();
    let (mut visits, mut nonzero, mut px) = (0u64, 0u64, 0u64);
    for y in 0..512 {
        for x in 0..512 {
            let d = b.dir_unnormalized(x as f32 + 0.5, y as f32 + 0.5);
            let dn = d.normalize();
            if let Some((t0, t1)) = bx.intersect(b.origin, dn) {
                px += 1;
                let (z0, z1) = (t0 / d.length(), t1 / d.length());
                let mut k = (z0 / dz).floor();
                let s = dz * d * lit.inv_cell;
                let mut tr = 1.0f32;
                while k * dz <= z1 {
                    let v = lit.sample(ce + (k + 0.5) * s);
                    visits += 1;
                    if v.x > 0.0 {
                        nonzero += 1;
                        tr *= (-v.x * dz * d.length()).exp();
                        if tr < 0.002 {
                            break;
                        }
                    }
                    k += 1.0;
                }
            }
        }
    }
    println!("pixels in bounds {px}, visits {visits}, nonzero {nonzero}");
    let t = Instant::now();
    let mut s = glam::Vec4::ZERO;
    let mut r = nimbus_core::rng::SplitMix64::new(1);
    let pts: Vec<glam::Vec3> = (0..1_000_000)
        .map(|_| glam::Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) * (n as f32))
        .collect();
    let t0 = Instant::now();
    for p in &pts {
        s += lit.sample(*p);
    }
    println!("random sample {:.2} ns {s}", t0.elapsed().as_secs_f64() * 1e3);
    let _ = t;
    let r = raster::Raster::default();
    let inp = RenderInput { lit: Some(&lit), ..RenderInput::new(&scene, Some(&light), &cam) };
    r.render(&inp).unwrap();
    for _ in 0..20 {
        let t = Instant::now();
        r.render(&inp).unwrap();
        println!("raster {:.2} ms", t.elapsed().as_secs_f64() * 1e3);
    }
    let e = raster::Raster { step: 1000.0, ..r };
    for _ in 0..3 {
        let t = Instant::now();
        e.render(&inp).unwrap();
        println!("raster nearly-empty {:.2} ms", t.elapsed().as_secs_f64() * 1e3);
    }
}
#[allow(dead_code)]
fn unused() {}
