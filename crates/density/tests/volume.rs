//! Volume files: round trips, hand-written bytes, byte-exact output, and bad input.

use glam::Vec3;
use nimbus_core::rng::SplitMix64;
use nimbus_core::{Bbox, Dims};
use nimbus_density::volume::{
    decode_vol, encode_vol, read_npy, read_vol, read_volume, vol_info, write_npy, write_vol, write_volume,
};
use nimbus_density::DensityGrid;
use std::path::PathBuf;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("nimbus-density-vol-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

fn random_grid(r: &mut SplitMix64, d: Dims, bbox: Bbox) -> DensityGrid {
    let special = [0.0f32, 1.0, f32::MIN_POSITIVE, 1e-40, 3.4e38, 0.1];
    let data = (0..d.cells())
        .map(
            |_| if r.next_u64() % 4 == 0 { special[(r.next_u64() % 6) as usize] } else { r.next_f32() * 7.0 },
        )
        .collect();
    DensityGrid::from_data(d, bbox, data).unwrap()
}

fn same_bits(a: &DensityGrid, b: &DensityGrid) {
    assert_eq!(a.dims, b.dims);
    assert_eq!(a.bbox, b.bbox);
    assert!(a.data.iter().zip(&b.data).all(|(x, y)| x.to_bits() == y.to_bits()));
}

#[test]
fn vol_and_npy_round_trip_bit_exactly() {
    let mut r = SplitMix64::new(11);
    for (n, (nx, ny, nz)) in [(1, 1, 1), (7, 3, 5), (65, 2, 9)].into_iter().enumerate() {
        let d = Dims::new(nx, ny, nz, 4.0).unwrap();
        let bbox = Bbox::new(Vec3::new(-1.5, 0.25, -3.0), Vec3::new(2.0, 0.5, 1e3)).unwrap();
        let g = random_grid(&mut r, d, bbox);
        let vol = tmp(&format!("rt{n}.vol"));
        write_vol(&vol, &g).unwrap();
        same_bits(&read_vol(&vol).unwrap(), &g);
        same_bits(&decode_vol(&encode_vol(&g)).unwrap(), &g);
        let npy = tmp(&format!("rt{n}.npy"));
        write_npy(&npy, &g).unwrap();
        same_bits(&read_npy(&npy, Some(bbox)).unwrap(), &g);
        // By extension, and .npy without a box spans one unit per cell.
        write_volume(&tmp(&format!("rt{n}.VOL")), &g).unwrap();
        same_bits(&read_volume(&tmp(&format!("rt{n}.VOL")), None).unwrap(), &g);
        assert_eq!(read_volume(&npy, None).unwrap().bbox, Bbox::unit_cells(d));
    }
    assert!(write_volume(
        &tmp("x.raw"),
        &random_grid(
            &mut r,
            Dims::new(1, 1, 1, 4.0).unwrap(),
            Bbox::unit_cells(Dims::new(1, 1, 1, 4.0).unwrap())
        )
    )
    .is_err());
}

/// A 2×3×2 grid over [0,2]×[0,3]×[0,4] whose value at (i, j, k) is i + 2j + 6k, spelled out.
const TINY_VOL: [u8; 96] = [
    b'V', b'O', b'L', 3, // magic, version
    1, 0, 0, 0, // encoding: float32
    2, 0, 0, 0, // xres
    3, 0, 0, 0, // yres
    2, 0, 0, 0, // zres
    1, 0, 0, 0, // channels
    0, 0, 0, 0, // xmin 0.0
    0, 0, 0, 0, // ymin 0.0
    0, 0, 0, 0, // zmin 0.0
    0, 0, 0, 0x40, // xmax 2.0
    0, 0, 0x40, 0x40, // ymax 3.0
    0, 0, 0x80, 0x40, // zmax 4.0
    0, 0, 0, 0, // (0,0,0) = 0
    0, 0, 0x80, 0x3f, // (1,0,0) = 1
    0, 0, 0, 0x40, // (0,1,0) = 2
    0, 0, 0x40, 0x40, // (1,1,0) = 3
    0, 0, 0x80, 0x40, // (0,2,0) = 4
    0, 0, 0xa0, 0x40, // (1,2,0) = 5
    0, 0, 0xc0, 0x40, // (0,0,1) = 6
    0, 0, 0xe0, 0x40, // (1,0,1) = 7
    0, 0, 0, 0x41, // (0,1,1) = 8
    0, 0, 0x10, 0x41, // (1,1,1) = 9
    0, 0, 0x20, 0x41, // (0,2,1) = 10
    0, 0, 0x30, 0x41, // (1,2,1) = 11
];

#[test]
fn hand_written_vol_loads_right_values_at_right_places() {
    let p = tmp("tiny.vol");
    std::fs::write(&p, TINY_VOL).unwrap();
    let g = read_vol(&p).unwrap();
    assert_eq!(g.dims, Dims { nx: 2, ny: 3, nz: 2 });
    assert_eq!(g.bbox, Bbox::new(Vec3::ZERO, Vec3::new(2.0, 3.0, 4.0)).unwrap());
    for k in 0..2 {
        for j in 0..3 {
            for i in 0..2 {
                assert_eq!(g.at(i, j, k), (i + 2 * j + 6 * k) as f32);
                // Cell centres: x = i + 0.5, y = j + 0.5, z = 2k + 1.
                let c = Vec3::new(i as f32 + 0.5, j as f32 + 0.5, 2.0 * k as f32 + 1.0);
                assert_eq!(g.sample(c), (i + 2 * j + 6 * k) as f32);
            }
        }
    }
    // Halfway between (0,0,0) and (0,0,1) along z.
    assert_eq!(g.sample(Vec3::new(0.5, 0.5, 2.0)), 3.0);
    // Writing it back gives the same bytes.
    assert_eq!(encode_vol(&g), TINY_VOL);
}

#[test]
fn written_files_follow_the_formats_byte_for_byte() {
    let d = Dims::new(3, 1, 2, 4.0).unwrap();
    let bbox = Bbox::new(Vec3::new(-1.0, -2.0, -3.0), Vec3::new(1.0, 2.0, 3.0)).unwrap();
    let vals = [0.5f32, 1.0, 0.0, 2.0, 0.25, 3.0];
    let g = DensityGrid::from_data(d, bbox, vals.to_vec()).unwrap();
    let mut want = b"VOL\x03".to_vec();
    for v in [1i32, 3, 1, 2, 1] {
        want.extend_from_slice(&v.to_le_bytes());
    }
    for v in [-1.0f32, -2.0, -3.0, 1.0, 2.0, 3.0].iter().chain(&vals) {
        want.extend_from_slice(&v.to_le_bytes());
    }
    let p = tmp("exact.vol");
    write_vol(&p, &g).unwrap();
    assert_eq!(std::fs::read(&p).unwrap(), want);

    // .npy exactly as numpy.save writes a float32 array of shape (2, 1, 3).
    let mut want = b"\x93NUMPY\x01\x00".to_vec();
    let dict = b"{'descr': '<f4', 'fortran_order': False, 'shape': (2, 1, 3), }";
    want.extend_from_slice(&118u16.to_le_bytes());
    want.extend_from_slice(dict);
    want.resize(127, b' ');
    want.push(b'\n');
    for v in vals {
        want.extend_from_slice(&v.to_le_bytes());
    }
    let p = tmp("exact.npy");
    write_npy(&p, &g).unwrap();
    assert_eq!(std::fs::read(&p).unwrap(), want);
}

fn vol_with(f: impl Fn(&mut Vec<u8>)) -> Vec<u8> {
    let mut b = TINY_VOL.to_vec();
    f(&mut b);
    b
}

fn set_i32(b: &mut [u8], at: usize, v: i32) {
    b[at..at + 4].copy_from_slice(&v.to_le_bytes());
}
fn set_f32(b: &mut [u8], at: usize, v: f32) {
    b[at..at + 4].copy_from_slice(&v.to_le_bytes());
}

#[test]
fn bad_vol_files_are_errors() {
    let cases: Vec<(&str, Vec<u8>)> = vec![
        ("empty", vec![]),
        ("magic", vol_with(|b| b[0] = b'X')),
        ("version", vol_with(|b| b[3] = 2)),
        ("encoding", vol_with(|b| set_i32(b, 4, 3))),
        ("channels", vol_with(|b| set_i32(b, 20, 3))),
        ("zero size", vol_with(|b| set_i32(b, 8, 0))),
        ("negative size", vol_with(|b| set_i32(b, 12, -3))),
        (
            "too large",
            vol_with(|b| {
                set_i32(b, 8, 65536);
                set_i32(b, 12, 65536);
                set_i32(b, 16, 65536)
            }),
        ),
        ("inverted box", vol_with(|b| set_f32(b, 24, 5.0))),
        ("zero box", vol_with(|b| set_f32(b, 40, 0.0))),
        ("nan box", vol_with(|b| set_f32(b, 28, f32::NAN))),
        ("nan density", vol_with(|b| set_f32(b, 52, f32::NAN))),
        ("negative density", vol_with(|b| set_f32(b, 60, -1.0))),
        ("infinite density", vol_with(|b| set_f32(b, 92, f32::INFINITY))),
        ("trailing", vol_with(|b| b.push(0))),
    ];
    for (what, bytes) in &cases {
        let p = tmp(&format!("bad-{}.vol", what.replace(' ', "-")));
        std::fs::write(&p, bytes).unwrap();
        let e = read_vol(&p).expect_err(what);
        assert!(e.location.is_some(), "{what}: {e}");
        assert!(decode_vol(bytes).is_err(), "{what}");
        // `nimbus check` reads only the header: it refuses the same files, except bad data.
        if !what.ends_with("density") {
            let h = vol_info(&p).expect_err(what);
            assert_eq!(h.message, e.message, "{what}");
        }
    }
    let ok = tmp("ok-info.vol");
    std::fs::write(&ok, vol_with(|_| {})).unwrap();
    let g = read_vol(&ok).unwrap();
    assert_eq!(vol_info(&ok).unwrap(), (g.dims, g.bbox));
    #[cfg(unix)]
    assert!(vol_info(std::path::Path::new("/dev/zero")).is_err());
    // Every truncation.
    for n in 0..TINY_VOL.len() {
        assert!(decode_vol(&TINY_VOL[..n]).is_err(), "truncated to {n}");
        let p = tmp("trunc.vol");
        std::fs::write(&p, &TINY_VOL[..n]).unwrap();
        assert!(read_vol(&p).is_err());
    }
    assert!(read_vol(&tmp("missing.vol")).is_err());
}

#[test]
fn bad_npy_files_are_errors() {
    let d = Dims::new(3, 1, 2, 4.0).unwrap();
    let good = tmp("good.npy");
    write_npy(&good, &DensityGrid::from_data(d, Bbox::unit_cells(d), vec![0.0; 6]).unwrap()).unwrap();
    let bytes = std::fs::read(&good).unwrap();
    let header = |dict: &str, data: &[u8]| {
        let mut b = b"\x93NUMPY\x01\x00".to_vec();
        let total = (10 + dict.len() + 1).div_ceil(64) * 64;
        b.extend_from_slice(&((total - 10) as u16).to_le_bytes());
        b.extend_from_slice(dict.as_bytes());
        b.resize(total - 1, b' ');
        b.push(b'\n');
        b.extend_from_slice(data);
        b
    };
    let f = |vals: &[f32]| vals.iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>();
    let cases: Vec<(&str, Vec<u8>)> = vec![
        ("uint8", header("{'descr': '|u1', 'fortran_order': False, 'shape': (2, 1, 3), }", &[0; 6])),
        ("int32", header("{'descr': '<i4', 'fortran_order': False, 'shape': (2, 1, 3), }", &[0; 24])),
        ("big endian", header("{'descr': '>f4', 'fortran_order': False, 'shape': (2, 1, 3), }", &[0; 24])),
        ("2-D", header("{'descr': '<f4', 'fortran_order': False, 'shape': (2, 3), }", &[0; 24])),
        ("zero axis", header("{'descr': '<f4', 'fortran_order': False, 'shape': (0, 1, 3), }", &[])),
        ("fortran", header("{'descr': '<f4', 'fortran_order': True, 'shape': (2, 1, 3), }", &[0; 24])),
        ("short data", header("{'descr': '<f4', 'fortran_order': False, 'shape': (2, 1, 3), }", &[0; 20])),
        (
            "nan",
            header(
                "{'descr': '<f4', 'fortran_order': False, 'shape': (2, 1, 3), }",
                &f(&[0.0, f32::NAN, 0.0, 0.0, 0.0, 0.0]),
            ),
        ),
        (
            "negative",
            header(
                "{'descr': '<f4', 'fortran_order': False, 'shape': (2, 1, 3), }",
                &f(&[0.0, 0.0, 0.0, 0.0, 0.0, -0.5]),
            ),
        ),
        (
            "huge",
            header("{'descr': '<f4', 'fortran_order': False, 'shape': (100000, 100000, 100000), }", &[0; 24]),
        ),
        ("garbage", b"hello world, not numpy".to_vec()),
    ];
    for (what, b) in &cases {
        let p = tmp(&format!("bad-{}.npy", what.replace(' ', "-")));
        std::fs::write(&p, b).unwrap();
        let e = read_npy(&p, None).expect_err(what);
        assert!(e.location.is_some(), "{what}: {e}");
    }
    for n in 0..bytes.len() {
        let p = tmp("trunc.npy");
        std::fs::write(&p, &bytes[..n]).unwrap();
        assert!(read_npy(&p, None).is_err(), "truncated to {n}");
    }
}

#[test]
fn corrupted_files_never_panic() {
    let mut r = SplitMix64::new(12);
    let d = Dims::new(5, 4, 3, 4.0).unwrap();
    let g = random_grid(&mut r, d, Bbox::unit_cells(d));
    let vol = encode_vol(&g);
    let npy_path = tmp("fuzz-src.npy");
    write_npy(&npy_path, &g).unwrap();
    let npy = std::fs::read(&npy_path).unwrap();
    for round in 0..400 {
        for (src, ext) in [(&vol, "vol"), (&npy, "npy")] {
            let mut b = src.clone();
            for _ in 0..1 + r.next_u64() % 4 {
                let at = (r.next_u64() % b.len() as u64) as usize;
                // Bias toward the header, where structure lives.
                let at = if round % 2 == 0 { at % 64.min(b.len()) } else { at };
                b[at] = r.next_u64() as u8;
            }
            let p = tmp(&format!("fuzz.{ext}"));
            std::fs::write(&p, &b).unwrap();
            let _ = read_volume(&p, None);
        }
    }
}

#[test]
fn reads_the_shared_mitsuba_check_volume() {
    // shared/ sits beside the repository (or beside the worktree folder).
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let Some(p) = ["../../../shared", "../../../../shared"]
        .iter()
        .map(|s| root.join(s).join("reference/mitsuba-check/cloud.vol"))
        .find(|p| p.exists())
    else {
        eprintln!("skipped: shared/reference/mitsuba-check/cloud.vol not found");
        return;
    };
    let g = read_vol(&p).unwrap();
    assert_eq!(g.dims, Dims { nx: 48, ny: 48, nz: 40 });
    assert_eq!(g.bbox.min, Vec3::new(-1.0, -1.0, 0.0));
    assert_eq!(g.bbox.max, Vec3::new(1.0, 1.0, 1.4));
    assert!(g.max_value() > 0.0);
    // And it writes back to the same bytes.
    assert_eq!(encode_vol(&g), std::fs::read(&p).unwrap());
}
