//! Physics oracle: on exact solutions of Einstein's equations the constraints vanish in the
//! continuum, so their finite-difference values must fall at the stencil's order (16× per
//! halving of dx for 4th order) at grid points common to all resolutions.

use std::path::PathBuf;

use gr::core::ccz4::{self, Ricci};
use gr::core::initial_data::{
    sample_boxes, BoxLayout, Excision, Gauge, KerrSchild, MetricInitialData,
};
use gr::core::{grtl, Boxes};
use ndarray::{s, Array5};
use serde_json::Value;

/// (max |H|, max |M_i| over the three components) at interior points `idx × idx × idx`
/// (indices into the interior) of box 0.
fn max_at(c: &Array5<f64>, idx: &[usize]) -> (f64, f64) {
    let (mut h, mut m): (f64, f64) = (0.0, 0.0);
    for &x in idx {
        for &y in idx {
            for &z in idx {
                h = h.max(c[[0, 0, x, y, z]].abs());
                for k in 1..4 {
                    m = m.max(c[[0, k, x, y, z]].abs());
                }
            }
        }
    }
    (h, m)
}

fn order(coarse: f64, fine: f64) -> f64 {
    (coarse / fine).log2()
}

fn graph_slice_meta() -> Value {
    let p = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../shared/data/graph_slice/graph_slice_meta.json"
    );
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

/// The graph slice of Minkowski space at dx = 1/16 … 1/128: max |H| and max |M_i| at the 27
/// common points reproduce the independent implementation's convergence table, and the
/// measured orders of the two finer pairs lie in [3.7, 4.3].
#[test]
fn graph_slice_converges_at_fourth_order() {
    let meta = graph_slice_meta();
    let levels = [(7usize, 16.0), (13, 32.0), (25, 64.0), (49, 128.0)];
    for (ricci, ham_key) in [
        (Ricci::Evolved, "Ham_evolved"),
        (Ricci::Metric, "Ham_metric"),
    ] {
        let mut hs = Vec::new();
        let mut ms = Vec::new();
        for (k, &(n, inv_dx)) in levels.iter().enumerate() {
            let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
                .join(format!("../shared/data/graph_slice/graph_slice_{n}.dat"));
            let boxes = grtl::read(&path, n).unwrap();
            let c = ccz4::constraints(&boxes, 1.0 / inv_dx, ricci, 0.0).unwrap();
            // Coarse interior index i (0..3) is full-box index 2^k (i + 2), interior 2^k (i+2) − 2.
            let idx: Vec<usize> = (0..3).map(|i| (1 << k) * (i + 2) - 2).collect();
            let (h, m) = max_at(&c, &idx);
            for (key, v) in [(ham_key, h), ("Mom_GRChombo_sign", m)] {
                let table = meta["convergence"][key][k]["max_abs_common_points"]
                    .as_f64()
                    .unwrap();
                assert!(
                    (v - table).abs() <= 1e-9 + 1e-6 * table.abs(),
                    "{key} at N = {n}: {v:e} vs table {table:e}"
                );
            }
            hs.push(h);
            ms.push(m);
        }
        for (name, v) in [(ham_key, &hs), ("Mom", &ms)] {
            for k in 1..3 {
                let p = order(v[k], v[k + 1]);
                assert!(
                    (3.7..=4.3).contains(&p),
                    "{name}: order {p} between levels {k} and {}",
                    k + 1
                );
            }
        }
    }
}

/// A boosted, spinning Kerr black hole in Kerr–Schild coordinates, sampled by the project's
/// own initial-data generator away from the ring singularity.
fn kerr_box(dx: f64, n: usize) -> Boxes {
    let st = KerrSchild::builder(1.0)
        .spin(0.6)
        .velocity([0.3, -0.1, 0.2])
        .build()
        .unwrap();
    sample(st, dx, n)
}

/// A Schwarzschild black hole (mass 1) in Kerr–Schild coordinates, in the same region.
fn schwarzschild_box(dx: f64, n: usize) -> Boxes {
    sample(KerrSchild::schwarzschild(1.0).unwrap(), dx, n)
}

fn sample(st: KerrSchild, dx: f64, n: usize) -> Boxes {
    let data = MetricInitialData::new(st, Gauge::Metric);
    let layout = BoxLayout::single([2.0, -0.5, 0.25], dx, n);
    sample_boxes(&data, &layout, &Excision::none())
        .unwrap()
        .boxes
}

/// Kerr–Schild: non-trivial h_ij, K, A_ij and Γ^i; the constraint violation falls at 4th
/// order for both Ricci variants at the points common to dx = 1/8 … 1/64.
#[test]
fn boosted_kerr_schild_converges_at_fourth_order() {
    converges_at_fourth_order(kerr_box);
}

/// Schwarzschild in Kerr–Schild coordinates: the same check.
#[test]
fn schwarzschild_converges_at_fourth_order() {
    converges_at_fourth_order(schwarzschild_box);
}

fn converges_at_fourth_order(make: fn(f64, usize) -> Boxes) {
    let levels: Vec<(usize, f64)> = (0..4)
        .map(|k| ((8usize << k) + 1, 1.0 / f64::from(8u32 << k)))
        .collect();
    let boxes: Vec<Boxes> = levels.iter().map(|&(n, dx)| make(dx, n)).collect();
    for ricci in [Ricci::Metric, Ricci::Evolved] {
        let mut hs = Vec::new();
        let mut ms = Vec::new();
        for (k, (b, &(_, dx))) in boxes.iter().zip(&levels).enumerate() {
            let c = ccz4::constraints(b, dx, ricci, 0.0).unwrap();
            // The interior of the coarsest box: full-box indices 2..=6 there, 2^k (i + 2) here.
            let idx: Vec<usize> = (0..5).map(|i| (1 << k) * (i + 2) - 2).collect();
            let (h, m) = max_at(&c, &idx);
            hs.push(h);
            ms.push(m);
        }
        let orders = |v: &[f64]| -> Vec<f64> { v.windows(2).map(|w| order(w[0], w[1])).collect() };
        let (oh, om) = (orders(&hs), orders(&ms));
        eprintln!("{ricci:?}: max|H| {hs:?} orders {oh:.3?}; max|M| {ms:?} orders {om:.3?}");
        for o in oh[1..].iter().chain(&om[1..]) {
            assert!(
                (3.7..=4.3).contains(o),
                "{ricci:?}: measured order {o} outside [3.7, 4.3]"
            );
        }
    }
}

/// Sanity of the test itself: the same data with the evolved Γ̂^i replaced by zeros is not a
/// solution any more, and the evolved-Ricci H then does not converge.
#[test]
fn inconsistent_gamma_does_not_converge() {
    let mut hs = Vec::new();
    for k in 1..3 {
        let (n, dx) = ((8usize << k) + 1, 1.0 / f64::from(8u32 << k));
        let mut b = kerr_box(dx, n);
        for g in ["Gamma1", "Gamma2", "Gamma3"] {
            let v = b.var_index(g).unwrap();
            b.data.slice_mut(s![.., v, .., .., ..]).fill(0.0);
        }
        let c = ccz4::constraints(&b, dx, Ricci::Evolved, 0.0).unwrap();
        let idx: Vec<usize> = (0..5).map(|i| (1 << k) * (i + 2) - 2).collect();
        hs.push(max_at(&c, &idx).0);
    }
    assert!(
        order(hs[0], hs[1]).abs() < 0.5,
        "H with Γ̂ = 0 should not converge: {hs:?}"
    );
}

gr::constraint! {
    /// The CCZ4 constraints with 6th-order stencils (the same equations as `Ccz4Evolved`).
    pub struct Ccz4Sixth;
    order 6;
    fields { chi (conformal_factor), h_ij (symmetric, metric), K, A_ij (symmetric), Gamma^i }
    Ham = ricci_scalar(Gamma) + 2/3 K^2 - A_kl A^kl;
    Mom_i = h^jk (d_k A_ij - chris^l_ki A_lj - chris^l_kj A_il)
            - 3/2 h^jk A_ij d_k chi / chi - 2/3 d_i K;
}

/// `order 6` selects GRChombo's 6th-order stencils (3 ghost points): on the Kerr–Schild data
/// the violation falls at 6th order.
#[test]
fn sixth_order_kernel_converges_at_sixth_order() {
    use gr::core::cpu;
    let levels: Vec<(usize, f64)> = (0..3)
        .map(|k| ((8usize << k) + 1, 1.0 / f64::from(8u32 << k)))
        .collect();
    let mut hs = Vec::new();
    let mut ms = Vec::new();
    for (k, &(n, dx)) in levels.iter().enumerate() {
        let c = cpu::forward::<Ccz4Sixth>(&kerr_box(dx, n), dx, &[]).unwrap();
        // Coarsest interior: full-box indices 3..=5; here 2^k (i + 3), interior index − 3.
        let idx: Vec<usize> = (0..3).map(|i| (1 << k) * (i + 3) - 3).collect();
        let (h, m) = max_at(&c, &idx);
        hs.push(h);
        ms.push(m);
    }
    let oh = order(hs[1], hs[2]);
    let om = order(ms[1], ms[2]);
    eprintln!("6th order: max|H| {hs:?} (order {oh:.3}), max|M| {ms:?} (order {om:.3})");
    for o in [oh, om] {
        assert!(
            (5.6..=6.4).contains(&o),
            "measured order {o} outside [5.6, 6.4]"
        );
    }
}

/// A spinning (not boosted) Kerr black hole: stationary in Kerr–Schild coordinates.
fn spinning_kerr_box(dx: f64, n: usize) -> Boxes {
    sample(KerrSchild::kerr(1.0, 0.6).unwrap(), dx, n)
}

/// The gauge source terms off (`lapse_coeff`, `lapse_advec_coeff`, `shift_advec_coeff`,
/// `shift_Gamma_coeff` = 0): with B = 0 the lapse, shift and B^i do not change but by
/// dissipation.
const FROZEN_GAUGE: [(&str, f64); 4] = [
    ("lapse_coeff", 0.0),
    ("lapse_advec_coeff", 0.0),
    ("shift_advec_coeff", 0.0),
    ("shift_Gamma_coeff", 0.0),
];

/// Per variable, max |rhs − exact| at the points common to dx = 1/8 … 1/64 (the interior of
/// the coarsest box), for the right-hand side of `formulation` with [`FROZEN_GAUGE`] on the
/// boxes `make` samples; `exact` gives ∂_t of the solution on a level's interior (`None`: 0).
fn rhs_errors(
    make: &dyn Fn(f64, usize) -> Boxes,
    exact: Option<&dyn Fn(f64, usize) -> Array5<f64>>,
    formulation: gr::core::ccz4_rhs::Formulation,
) -> Vec<Vec<f64>> {
    let mut maxima = vec![Vec::new(); gr::core::CCZ4_VARS.len()];
    for k in 0..4 {
        let (n, dx) = ((8usize << k) + 1, 1.0 / f64::from(8u32 << k));
        let mut r = gr::core::ccz4_rhs::rhs(&make(dx, n), dx, formulation, &FROZEN_GAUGE).unwrap();
        if let Some(exact) = exact {
            r -= &exact(dx, n);
        }
        // The interior of the coarsest box: full-box indices 3..=5 there, 2^k (i + 3) here.
        let idx: Vec<usize> = (0..3).map(|i| (1 << k) * (i + 3) - 3).collect();
        for (v, m) in maxima.iter_mut().enumerate() {
            let mut x: f64 = 0.0;
            for &i in &idx {
                for &j in &idx {
                    for &l in &idx {
                        x = x.max(r[[0, v, i, j, l]].abs());
                    }
                }
            }
            m.push(x);
        }
    }
    maxima
}

/// Checks that the errors of each variable in `vars` fall at least at 4th order between the
/// finer levels (the dissipation-only ones at 5th), or are exactly zero at every level.
fn check_orders(what: &str, maxima: &[Vec<f64>], vars: &[&str]) {
    for (name, m) in gr::core::CCZ4_VARS.iter().zip(maxima) {
        let orders: Vec<f64> = m.windows(2).map(|w| order(w[0], w[1])).collect();
        let shown: Vec<String> = m.iter().map(|x| format!("{x:.2e}")).collect();
        eprintln!("{what} {name}: max error {shown:?} orders {orders:.3?}");
        if !vars.contains(name) || m.iter().all(|&x| x == 0.0) {
            continue;
        }
        for o in &orders[1..] {
            assert!(
                (3.7..=5.3).contains(o),
                "{what} rhs of {name}: measured order {o} outside [3.7, 5.3] ({shown:?})"
            );
        }
    }
}

/// The CCZ4 and BSSN right-hand sides on a stationary black hole in its own stationary gauge
/// (Kerr–Schild lapse and shift, B = 0, [`FROZEN_GAUGE`], so ∂_t = 0 exactly for all 25
/// variables): every right-hand side falls at 4th order (the lapse's, shift's and B's, which
/// are their dissipation alone at GRTeclyn's default σ = 0.1, at 5th).
#[test]
fn rhs_of_stationary_black_holes_converges_at_fourth_order() {
    use gr::core::ccz4_rhs::Formulation;
    for (what, make) in [
        (
            "Schwarzschild",
            schwarzschild_box as fn(f64, usize) -> Boxes,
        ),
        ("spinning Kerr", spinning_kerr_box),
    ] {
        for f in [Formulation::Ccz4, Formulation::Bssn] {
            let m = rhs_errors(&make, None, f);
            check_orders(&format!("{what} {f:?}"), &m, &gr::core::CCZ4_VARS);
        }
    }
}

/// A boosted black hole moves: its data are u(t, x) = u(0, x − v t), so the exact ∂_t u =
/// −v^k ∂_k u, here by 4th-order differences of the sampled data in time (samples shifted by
/// ±v δ, ±2 v δ, δ = 1e-3: errors ~1e-13, far below the finest level's). The right-hand sides
/// of the 18 geometric variables (χ, h_ij, K, A_ij, Θ, Γ^i) converge to it at 4th order; the
/// gauge variables follow their own equations, not the boost.
#[test]
fn rhs_of_a_boosted_black_hole_converges_to_its_motion() {
    use gr::core::ccz4_rhs::Formulation;
    let st = || {
        KerrSchild::builder(1.0)
            .spin(0.6)
            .velocity([0.3, -0.1, 0.2])
            .build()
            .unwrap()
    };
    let v = st().boost().velocity();
    let at = |dx: f64, n: usize, shift: f64| {
        let data = MetricInitialData::new(st(), Gauge::Metric);
        let o = [2.0 - v[0] * shift, -0.5 - v[1] * shift, 0.25 - v[2] * shift];
        let layout = BoxLayout::single(o, dx, n);
        sample_boxes(&data, &layout, &Excision::none())
            .unwrap()
            .boxes
    };
    let delta = 1e-3;
    let exact = |dx: f64, n: usize| {
        let u = |s: f64| at(dx, n, s * delta).data;
        let dt = (8.0 * (u(1.0) - u(-1.0)) - (u(2.0) - u(-2.0))) / (12.0 * delta);
        dt.slice(s![.., .., 3..n - 3, 3..n - 3, 3..n - 3])
            .to_owned()
    };
    let geometric = &gr::core::CCZ4_VARS[..18];
    for f in [Formulation::Ccz4, Formulation::Bssn] {
        let m = rhs_errors(&|dx, n| at(dx, n, 0.0), Some(&exact), f);
        check_orders(&format!("boosted Kerr {f:?}"), &m, geometric);
    }
}
