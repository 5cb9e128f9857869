//! The reusing, occupancy-sparse blend against the allocating reference `blend` +
//! `Occupancy::blend`: bit for bit, for every α, with buffers reused across changing occupancy.

use nimbus_core::rng::SplitMix64;
use nimbus_core::{Bbox, BitGrid, Dims};
use nimbus_density::{
    blend, blend_into, Blender, Boundary, DensityBuilder, DensityGrid, KernelSpec, Occupancy, Source,
};

/// Sparse random cloud: a few boxes of random bits (density `p` inside), empty elsewhere.
fn sparse_bits(d: Dims, boxes: usize, p: f32, r: &mut SplitMix64) -> BitGrid {
    let mut g = BitGrid::zeros(d);
    for _ in 0..boxes {
        let lo = [d.nx, d.ny, d.nz].map(|n| (r.next_u64() % n as u64) as usize);
        let ext = [d.nx, d.ny, d.nz].map(|n| 1 + (r.next_u64() % (n as u64 / 3 + 1)) as usize);
        for k in lo[2]..(lo[2] + ext[2]).min(d.nz) {
            for j in lo[1]..(lo[1] + ext[1]).min(d.ny) {
                for i in lo[0]..(lo[0] + ext[0]).min(d.nx) {
                    if r.next_f32() < p {
                        g.set(i, j, k, true);
                    }
                }
            }
        }
    }
    g
}

/// A sparse imported-style grid: random values (including exact 0, 1, −0.0 and subnormals)
/// in a few boxes, with its occupancy built from the values.
fn sparse_values(d: Dims, brick: usize, r: &mut SplitMix64) -> (DensityGrid, Occupancy) {
    let bits = sparse_bits(d, 3, 0.6, r);
    let mut data = vec![0.0f32; d.cells()];
    for k in 0..d.nz {
        for j in 0..d.ny {
            for i in 0..d.nx {
                let v = &mut data[d.index(i, j, k)];
                if bits.get(i, j, k) {
                    *v = match r.next_u64() % 6 {
                        0 => 1.0,
                        1 => f32::from_bits(1 + (r.next_u64() % 5) as u32), // subnormal
                        2 => -0.0,
                        _ => r.next_f32() * 2.0,
                    };
                } else if r.next_u64() % 50 == 0 {
                    *v = -0.0;
                }
            }
        }
    }
    let g = DensityGrid::from_data(d, Bbox::unit_cells(d), data).unwrap();
    let o = Occupancy::build(&g, brick);
    (g, o)
}

fn bits_of(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

fn assert_same(
    got: (&DensityGrid, &Occupancy),
    a: (&DensityGrid, &Occupancy),
    b: (&DensityGrid, &Occupancy),
    alpha: f32,
) {
    let want = blend(a.0, b.0, alpha).unwrap();
    let want_occ = Occupancy::blend(a.1, b.1, alpha).unwrap();
    assert_eq!(got.0.dims, want.dims);
    assert_eq!(got.0.bbox, want.bbox);
    assert!(bits_of(&got.0.data) == bits_of(&want.data), "density differs at alpha {alpha}");
    assert_eq!((got.1.brick, got.1.bdims), (want_occ.brick, want_occ.bdims));
    assert!(bits_of(&got.1.max) == bits_of(&want_occ.max), "majorants differ at alpha {alpha}");
}

fn alphas(r: &mut SplitMix64) -> [f32; 6] {
    [0.0, 1.0, r.next_f32(), r.next_f32(), 0.5, 1.0 - f32::EPSILON]
}

#[test]
fn matches_blend_on_random_sparse_builds_with_reused_buffers() {
    let mut r = SplitMix64::new(41);
    let k = KernelSpec::boxed(1, Boundary::Zero).unwrap();
    for (d, brick) in [((26, 18, 13), 4), ((33, 20, 17), 8), ((16, 16, 16), 4), ((9, 5, 7), 2)] {
        let d = Dims::new(d.0, d.1, d.2, 4.0).unwrap();
        let bb = Bbox::unit_cells(d);
        let mut builders: Vec<DensityBuilder> =
            (0..2).map(|_| DensityBuilder::new(k.clone(), d, bb, brick).unwrap()).collect();
        // One output reused across frames whose occupancy changes (clouds appear and vanish).
        let mut out = DensityGrid::zeros(
            Dims::new(1, 1, 1, 4.0).unwrap(),
            Bbox::unit_cells(Dims::new(1, 1, 1, 4.0).unwrap()),
        )
        .unwrap();
        let mut out_occ = Occupancy::build(&out, 1);
        let mut ptr = None;
        for frame in 0..12 {
            let boxes = [0, 1, 3, 2, 0, 4][frame % 6];
            builders[frame % 2].rebuild(&Source::new(&sparse_bits(d, boxes, 0.5, &mut r))).unwrap();
            let (a, b) = (&builders[(frame + 1) % 2], &builders[frame % 2]);
            for alpha in alphas(&mut r) {
                blend_into(a.grid(), b.grid(), a.occupancy(), b.occupancy(), alpha, &mut out, &mut out_occ)
                    .unwrap();
                assert_same((&out, &out_occ), (a.grid(), a.occupancy()), (b.grid(), b.occupancy()), alpha);
                // After the first call the buffers are reused, never reallocated.
                let p = (out.data.as_ptr(), out_occ.max.as_ptr());
                assert_eq!(*ptr.get_or_insert(p), p);
            }
        }
    }
}

#[test]
fn matches_blend_on_imported_values_with_signed_zeros_and_subnormals() {
    let mut r = SplitMix64::new(5);
    for (d, brick) in [((21, 14, 11), 4), ((17, 9, 16), 8), ((8, 8, 8), 1)] {
        let d = Dims::new(d.0, d.1, d.2, 4.0).unwrap();
        let mut blender = Blender::new();
        assert!(blender.output().is_none());
        for _ in 0..8 {
            let (a, oa) = sparse_values(d, brick, &mut r);
            let (b, ob) = sparse_values(d, brick, &mut r);
            for alpha in alphas(&mut r) {
                let got = blender.blend(&a, &b, &oa, &ob, alpha).unwrap();
                assert_same(got, (&a, &oa), (&b, &ob), alpha);
            }
            // The endpoints are the inputs (up to −0.0 → +0.0, as `blend` does).
            let (g, o) = blender.blend(&a, &b, &oa, &ob, 0.0).unwrap();
            assert!(g.data.iter().zip(&a.data).all(|(x, y)| x == y));
            assert_eq!(o, &oa);
            let (g, o) = blender.blend(&a, &b, &oa, &ob, 1.0).unwrap();
            assert!(g.data.iter().zip(&b.data).all(|(x, y)| x == y));
            assert_eq!(o, &ob);
        }
    }
}

#[test]
fn blended_majorants_bound_subnormal_blends() {
    // Equal subnormal inputs: the weighted majorant rounds to zero, the blended value does not.
    let d = Dims::new(4, 4, 4, 4.0).unwrap();
    let tiny = f32::from_bits(1);
    let g = DensityGrid::from_data(d, Bbox::unit_cells(d), vec![tiny; d.cells()]).unwrap();
    let o = Occupancy::build(&g, 4);
    let m = blend(&g, &g, 0.5).unwrap();
    let mo = Occupancy::blend(&o, &o, 0.5).unwrap();
    assert_eq!(m.data[0], tiny);
    assert!(mo.max[0] >= tiny);
}

#[test]
fn rejects_mismatched_inputs() {
    let d = Dims::new(8, 8, 8, 4.0).unwrap();
    let g = DensityGrid::zeros(d, Bbox::unit_cells(d)).unwrap();
    let o4 = Occupancy::build(&g, 4);
    let o2 = Occupancy::build(&g, 2);
    let other = DensityGrid::zeros(Dims::new(8, 8, 9, 4.0).unwrap(), Bbox::unit_cells(d)).unwrap();
    let mut out = g.clone();
    let mut oo = o4.clone();
    assert!(blend_into(&g, &other, &o4, &o4, 0.5, &mut out, &mut oo).is_err());
    assert!(blend_into(&g, &g, &o4, &o2, 0.5, &mut out, &mut oo).is_err());
    assert!(blend_into(&g, &g, &o4, &Occupancy::build(&other, 4), 0.5, &mut out, &mut oo).is_err());
    for alpha in [f32::NAN, -0.5, 1.5, f32::INFINITY] {
        assert!(blend_into(&g, &g, &o4, &o4, alpha, &mut out, &mut oo).is_err());
        assert!(Blender::new().blend(&g, &g, &o4, &o4, alpha).is_err());
    }
    blend_into(&g, &g, &o4, &o4, 0.5, &mut out, &mut oo).unwrap();
}

#[test]
fn misshapen_output_buffers_are_replaced_not_trusted() {
    let mut r = SplitMix64::new(77);
    let d = Dims::new(12, 10, 9, 4.0).unwrap();
    let (a, oa) = sparse_values(d, 4, &mut r);
    let (b, ob) = sparse_values(d, 4, &mut r);
    // Non-zero data with a majorant list that does not fit, and a grid of another size.
    let mut out = DensityGrid::from_data(d, a.bbox, vec![0.5; d.cells()]).unwrap();
    let mut out_occ = Occupancy { max: vec![0.0; 3], ..oa.clone() };
    blend_into(&a, &b, &oa, &ob, 0.25, &mut out, &mut out_occ).unwrap();
    assert_same((&out, &out_occ), (&a, &oa), (&b, &ob), 0.25);
    let small = Dims::new(4, 4, 4, 4.0).unwrap();
    let mut out = DensityGrid::from_data(small, Bbox::unit_cells(small), vec![0.5; small.cells()]).unwrap();
    let mut out_occ = Occupancy::build(&out, 4);
    blend_into(&a, &b, &oa, &ob, 0.75, &mut out, &mut out_occ).unwrap();
    assert_same((&out, &out_occ), (&a, &oa), (&b, &ob), 0.75);
}
