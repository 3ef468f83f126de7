//! Levels to boxes and back (`gr_core::tiles`): the values of the cut boxes against the
//! analytic field they were sampled from, the coarse fill's exactness on cubics for cell and
//! vertex data, the round trip through `paste`, and the measured convergence order of
//! restriction followed by interpolation.

use gr_core::amr::{Centering, Hierarchy, IndexBox, Level, Patch};
use gr_core::interp::{Interp, Method};
use gr_core::tiles::{cut, extract, paste, refine_level, restrict, Fill, Restriction, Source};
use gr_core::Boxes;
use ndarray::{s, Array4, Array5};

/// An analytic field.
type Field = fn([f64; 3]) -> f64;

/// A cubic in each variable (reproduced exactly by 4-point Lagrange interpolation).
fn cubic(p: [f64; 3]) -> f64 {
    let [x, y, z] = p;
    1.0 + 0.3 * x - 0.2 * y * y + 0.1 * x * y * z + 0.05 * z * z * z - 0.02 * x * x * x * y
}

/// A smooth, non-polynomial field.
fn smooth(p: [f64; 3]) -> f64 {
    let [x, y, z] = p;
    (1.3 * x).sin() * (0.7 * y).cos() * (0.5 * z).exp()
}

/// A patch over `bx` on level spacing `dx` (index 0 at `lo`) of the variables
/// `["a", "b"]` = (f, 2f).
fn patch(bx: IndexBox, dx: f64, lo: [f64; 3], centering: Centering, f: Field) -> Patch {
    let o = centering.offset();
    let [a, b, c] = bx.shape();
    let data = Array4::from_shape_fn((2, a, b, c), |(v, i, j, k)| {
        let idx = [i, j, k];
        let pos = std::array::from_fn(|d| lo[d] + ((bx.lo[d] + idx[d] as i64) as f64 + o) * dx);
        f(pos) * (v + 1) as f64
    });
    Patch { bx, data }
}

fn ibox(lo: [i64; 3], hi: [i64; 3]) -> IndexBox {
    IndexBox::new(lo, hi).unwrap()
}

/// Two levels: level 0 one patch over its whole domain of `n0³` points from `lo`, level 1
/// (ratio 2) the patches `fine`.
fn hierarchy(
    centering: Centering,
    n0: i64,
    dx0: f64,
    lo: [f64; 3],
    fine: &[IndexBox],
    f: Field,
) -> Hierarchy {
    let dom0 = ibox([0; 3], [n0 - 1; 3]);
    let dx1 = dx0 / 2.0;
    Hierarchy {
        vars: vec!["a".into(), "b".into()],
        time: 0.0,
        prob_lo: lo,
        prob_hi: lo.map(|l| l + n0 as f64 * dx0),
        centering,
        ref_ratios: vec![2],
        levels: vec![
            Level {
                dx: dx0,
                domain: dom0,
                step: 0,
                patches: vec![patch(dom0, dx0, lo, centering, f)],
            },
            Level {
                dx: dx1,
                domain: dom0.refine(2),
                step: 0,
                patches: fine
                    .iter()
                    .map(|b| patch(*b, dx1, lo, centering, f))
                    .collect(),
            },
        ],
    }
}

#[test]
fn cut_boxes_hold_the_level_values_and_paste_puts_them_back() {
    // Two adjacent fine patches, 12 and 6 wide along x: the second is narrower than a tile.
    let fine = [
        ibox([8, 8, 8], [19, 17, 17]),
        ibox([20, 8, 8], [25, 17, 17]),
    ];
    let h = hierarchy(Centering::Cell, 16, 0.1, [0.0; 3], &fine, smooth);
    let lb = cut(&h, 1, 8, 3, Fill::Flat, None).unwrap();
    assert_eq!(lb.boxes.n(), 14);
    let n = lb.boxes.n();
    let mut counts = [0; 3];
    for b in 0..lb.tiles.len() {
        for (i, j, k) in
            (0..n).flat_map(|i| (0..n).flat_map(move |j| (0..n).map(move |k| (i, j, k))))
        {
            let o = lb.origins[b];
            let pos = [
                o[0] + i as f64 * lb.dx,
                o[1] + j as f64 * lb.dx,
                o[2] + k as f64 * lb.dx,
            ];
            let want = match lb.source(b, [i, j, k]) {
                Source::Level => {
                    counts[0] += 1;
                    smooth(pos)
                }
                Source::Flat => {
                    counts[2] += 1;
                    0.0
                }
                Source::Coarse => panic!("no coarse fill was asked for"),
            };
            let got = lb.boxes.data[(b, 0, i, j, k)];
            assert!(
                (got - want).abs() < 1e-15,
                "box {b} ({i},{j},{k}): {got} vs {want}"
            );
        }
    }
    assert_eq!(lb.source_counts(), [counts[0], 0, counts[2]]);
    assert!(counts[0] > 0 && counts[2] > 0);

    // The interiors back onto the patches: bit-identical, every point written.
    let g = lb.ghost;
    let interior = lb
        .boxes
        .data
        .slice(s![.., .., g..n - g, g..n - g, g..n - g])
        .to_owned();
    let all = Array4::from_elem((lb.tiles.len(), 8, 8, 8), true);
    let back = paste(&lb, &h.levels[1], interior.view(), &all).unwrap();
    assert_eq!(back, h.levels[1].patches);

    // With the kernel's ghost width, the points near the level's edge are dropped.
    let valid = lb.valid_interior(2);
    let pasted = paste(&lb, &h.levels[1], interior.view(), &valid).unwrap();
    for (p, orig) in pasted.iter().zip(&h.levels[1].patches) {
        for ((v, i, j, k), &val) in p.data.indexed_iter() {
            let q = [
                p.bx.lo[0] + i as i64,
                p.bx.lo[1] + j as i64,
                p.bx.lo[2] + k as i64,
            ];
            // Inside the union of the patches, 2 points from its faces.
            let inner = (q[0] >= 10 && q[0] <= 23)
                && (10..=15).contains(&q[1])
                && (10..=15).contains(&q[2]);
            if inner {
                assert_eq!(val, orig.data[(v, i, j, k)], "{q:?}");
            } else {
                assert!(val.is_nan(), "{q:?} should have no valid stencil: {val}");
            }
        }
    }
}

#[test]
fn the_coarse_fill_is_exact_on_cubics_for_cells_and_vertices() {
    for centering in [Centering::Cell, Centering::Vertex] {
        let fine = [ibox([10, 10, 10], [21, 21, 21])];
        let h = hierarchy(centering, 16, 0.1, [-0.3, 0.2, 0.1], &fine, cubic);
        let lb = cut(&h, 1, 6, 3, Fill::Coarse, None).unwrap();
        let [level, coarse, flat] = lb.source_counts();
        assert!(level > 0 && coarse > 0, "{centering:?}: {level} {coarse}");
        assert_eq!(
            flat, 0,
            "{centering:?}: the coarse level holds every stencil"
        );
        let n = lb.boxes.n();
        let mut worst = 0.0_f64;
        for b in 0..lb.tiles.len() {
            for ((v, i, j, k), &got) in lb.boxes.data.slice(s![b, .., .., .., ..]).indexed_iter() {
                let o = lb.origins[b];
                let pos = [
                    o[0] + i as f64 * lb.dx,
                    o[1] + j as f64 * lb.dx,
                    o[2] + k as f64 * lb.dx,
                ];
                let want = cubic(pos) * (v + 1) as f64;
                worst = worst.max((got - want).abs());
                assert!(i < n && j < n && k < n);
            }
        }
        assert!(worst < 1e-13, "{centering:?}: {worst:e}");
    }
}

#[test]
fn restriction_orders_are_measured() {
    // Error of the restricted values against the field at the coarse points, and of the
    // restriction interpolated back (4-point Lagrange, cell-centred alignment) against the
    // fine values, at two resolutions: the order is log2 of the ratio.
    let errors = |dx0: f64, how: Restriction| -> (f64, f64) {
        let n1 = 32_i64;
        let fine = ibox([0; 3], [n1 - 1; 3]);
        // Domains of the same number of points, centred on `c`.
        let c = [0.7, 0.4, 0.3];
        let lo = c.map(|x| x - n1 as f64 / 4.0 * dx0);
        let h = hierarchy(Centering::Cell, n1 / 2, dx0, lo, &[fine], smooth);
        let coarse = restrict(&h, 1, 2, how).unwrap();
        assert_eq!(coarse.dx, dx0);
        let cp = &coarse.patches[0];
        let mut e_restrict = 0.0_f64;
        for ((v, i, j, k), &val) in cp.data.indexed_iter() {
            if v > 0
                || [i, j, k]
                    .iter()
                    .any(|&x| x == 0 || x + 1 == cp.bx.shape()[0])
            {
                continue; // Lagrange4 reads beyond the patch there
            }
            let pos = [0, 1, 2].map(|d| lo[d] + ([i, j, k][d] as f64 + 0.5) * dx0);
            e_restrict = e_restrict.max((val - smooth(pos)).abs());
        }
        // Back to the fine grid: the 16³ coarse cells as one box, interpolated.
        let nc = 16;
        let mut data = Array5::zeros((1, 1, nc, nc, nc));
        data.slice_mut(s![0, 0, .., .., ..])
            .assign(&cp.data.slice(s![0, .., .., ..]));
        // Lagrange4 restriction has NaN-free values only inside; use the inner 14³.
        let inner = data
            .slice(s![.., .., 1..nc - 1, 1..nc - 1, 1..nc - 1])
            .to_owned();
        let boxes = Boxes::new(inner, vec!["a".into()]).unwrap();
        let interp = Interp::new(Method::Lagrange4, 2, false).unwrap();
        let up = interp.apply(&boxes).unwrap();
        // Coarse box origin index 1: fine cells from 2·1 + 5 = 7.
        let mut e_back = 0.0_f64;
        for ((_, _, i, j, k), &val) in up.data.indexed_iter() {
            let f = [0, 1, 2].map(|d| lo[d] + ((7 + [i, j, k][d]) as f64 + 0.5) * dx0 / 2.0);
            e_back = e_back.max((val - smooth(f)).abs());
        }
        (e_restrict, e_back)
    };
    let order = |how| {
        let (r1, b1) = errors(0.04, how);
        let (r2, b2) = errors(0.02, how);
        ((r1 / r2).log2(), (b1 / b2).log2())
    };
    let (avg_restrict, avg_back) = order(Restriction::Average);
    let (lag_restrict, lag_back) = order(Restriction::Lagrange4);
    eprintln!(
        "orders: average {avg_restrict:.2} (restricted), {avg_back:.2} (interpolated back); \
         lagrange4 {lag_restrict:.2}, {lag_back:.2}"
    );
    // The mean of the 8 fine centres is u + dx_f²/8 ∇²u + …: 2nd order as point values.
    assert!((1.8..2.3).contains(&avg_restrict), "{avg_restrict}");
    assert!((1.8..2.3).contains(&avg_back), "{avg_back}");
    assert!((3.7..4.5).contains(&lag_restrict), "{lag_restrict}");
    assert!((3.7..4.5).contains(&lag_back), "{lag_back}");
}

#[test]
fn bad_requests_are_errors() {
    let h = hierarchy(
        Centering::Cell,
        8,
        0.1,
        [0.0; 3],
        &[ibox([4; 3], [11; 3])],
        smooth,
    );
    assert!(cut(&h, 2, 8, 3, Fill::Flat, None).is_err());
    assert!(cut(&h, 0, 0, 3, Fill::Flat, None).is_err());
    assert!(restrict(&h, 1, 1, Restriction::Average).is_err());
    let boxes = [ibox([4; 3], [7; 3]), ibox([4; 3], [8; 3])];
    assert!(extract(&h, 1, &boxes, Fill::Flat, None).is_err());
    let inside = extract(&h, 1, &boxes[..1], Fill::Flat, None).unwrap();
    assert!(inside.all_from_level(0));
    let outside = extract(&h, 1, &[ibox([2; 3], [5; 3])], Fill::Flat, Some(&["b"])).unwrap();
    assert!(!outside.all_from_level(0));
    assert!(restrict(&h, 1, 4, Restriction::Lagrange4).is_err());
    let odd = hierarchy(
        Centering::Cell,
        8,
        0.1,
        [0.0; 3],
        &[ibox([3; 3], [10; 3])],
        smooth,
    );
    let err = restrict(&odd, 1, 2, Restriction::Average)
        .unwrap_err()
        .to_string();
    assert!(err.contains("patch 0") && err.contains("aligned"), "{err}");
}

#[test]
fn a_refined_level_is_exact_on_cubics_inside_and_nan_near_its_edges() {
    for (centering, align) in [(Centering::Cell, false), (Centering::Vertex, true)] {
        // Level 0 of two patches side by side (one narrower than a box), refined by 2.
        let mut h = hierarchy(centering, 24, 0.1, [-0.4, 0.3, 0.2], &[], cubic);
        let dom = h.levels[0].domain;
        h.levels.truncate(1);
        h.ref_ratios.clear();
        let (a, b) = (ibox([0; 3], [15, 23, 23]), ibox([16, 0, 0], [23, 23, 23]));
        h.levels[0].patches = [a, b]
            .iter()
            .map(|bx| patch(*bx, 0.1, h.prob_lo, centering, cubic))
            .collect();
        assert_eq!(dom, ibox([0; 3], [23; 3]));
        let interp = Interp::new(Method::Lagrange4, 2, align).unwrap();
        let r = refine_level(&h, 0, &interp, 12).unwrap();
        assert_eq!(r.level.dx, 0.05);
        let o = centering.offset();
        let (mut valued, mut worst) = (0, 0.0_f64);
        for p in &r.level.patches {
            for ((v, i, j, k), &val) in p.data.indexed_iter() {
                let idx = [i, j, k];
                let cell: [i64; 3] = std::array::from_fn(|d| p.bx.lo[d] + idx[d] as i64);
                // Fine points more than 3 coarse points inside the level's union have a value.
                let inner = cell.iter().all(|&c| (8..=38).contains(&c));
                if val.is_nan() {
                    assert!(!inner, "{centering:?}: {cell:?} has no value");
                    continue;
                }
                valued += 1;
                let pos = std::array::from_fn(|d| h.prob_lo[d] + (cell[d] as f64 + o) * 0.05);
                worst = worst.max((val - cubic(pos) * (v + 1) as f64).abs());
            }
        }
        assert!(valued > 0 && r.nan_points > 0, "{centering:?}");
        assert!(worst < 1e-12, "{centering:?}: {worst:e}");
    }
    // The alignment must match the centring.
    let h = hierarchy(Centering::Cell, 8, 0.1, [0.0; 3], &[], cubic);
    let wrong = Interp::new(Method::Lagrange4, 2, true).unwrap();
    assert!(refine_level(&h, 0, &wrong, 12).is_err());
}
