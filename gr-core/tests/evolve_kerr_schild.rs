//! A boosted Kerr–Schild black hole (Schwarzschild, M = 1, v = 0.2 along x, the interior
//! regularised inside r = M/2) evolved in the moving-puncture gauge with Sommerfeld faces: it
//! stays finite and moves along +x. Its coordinate speed is a property of the gauge, not v:
//! the Γ-driver's damping η holds the coordinates near the hole back (here 0.14 at η = 0.25
//! and 0.092 at η = 3; docs/evolution.md has the larger grid); the test checks the
//! direction, that the speed is below v and that it falls as η grows.

use gr_core::ccz4_rhs::{rhs_kernel, Formulation};
use gr_core::evolve::{Boundaries, Boundary, Evolution, Fixes, Setup, UniformGrid};
use gr_core::initial_data::{sample_boxes, Excision, KerrSchild};
use gr_core::{Gauge, MetricInitialData};

const V: f64 = 0.2;
const L: f64 = 12.0;
const N: usize = 48;

/// The evolution with damping `eta`, and the hole's initial centre.
fn boosted_hole(eta: f64) -> (Evolution, [f64; 3]) {
    let dx = L / N as f64;
    let mut rhs = rhs_kernel(Formulation::Ccz4).call();
    for (k, x) in [("shift_advec_coeff", 1.0), ("sigma", 0.3), ("eta", eta)] {
        rhs = rhs.param(k, x).unwrap();
    }
    let s = Boundary::Sommerfeld;
    let setup = Setup {
        grid: UniformGrid::new([N; 3], dx, [0.0; 3], N / 2).unwrap(),
        boundaries: Boundaries {
            lo: [s; 3],
            hi: [s; 3],
            center: [L / 2.0; 3],
            asymptotic: Boundaries::flat_space_asymptotics(),
        },
        fixes: Fixes::default(),
        rhs,
        dt_multiplier: 0.25,
    };
    // Off the cell centres and corners, so no point is near r = 0.
    let c0 = [
        L / 2.0 - 1.5 + 0.37 * dx,
        L / 2.0 + 0.13 * dx,
        L / 2.0 + 0.29 * dx,
    ];
    let hole = KerrSchild::builder(1.0)
        .velocity([V, 0.0, 0.0])
        .centre(c0)
        .build()
        .unwrap();
    let data = MetricInitialData::new(hole, Gauge::Metric);
    let layout = setup.grid.layout(3).unwrap();
    let sampled = sample_boxes(&data, &layout, &Excision::clamp(0.5)).unwrap();
    (Evolution::new(setup, sampled.boxes, 0.0, 0).unwrap(), c0)
}

/// The x of the centroid of `0.3 − χ` over the cells where χ < 0.3 (the hole's interior).
fn centre_x(e: &Evolution) -> f64 {
    let h = e.to_hierarchy().unwrap();
    let chi = h.var_index("chi").unwrap();
    let dx = e.setup().grid.dx;
    let (mut w, mut wx) = (0.0, 0.0);
    for p in &h.levels[0].patches {
        for ((i, _, _), &x) in p.data.index_axis(ndarray::Axis(0), chi).indexed_iter() {
            assert!(x.is_finite(), "chi is {x} at t = {}", e.time());
            if x < 0.3 {
                w += 0.3 - x;
                wx += (0.3 - x) * ((p.bx.lo[0] + i as i64) as f64 + 0.5) * dx;
            }
        }
    }
    assert!(w > 0.0, "no cell with chi < 0.3 at t = {}", e.time());
    wx / w
}

/// The hole's coordinate speed from t = 2 to t = 6 with damping `eta`.
fn speed(eta: f64) -> f64 {
    let (mut e, _) = boosted_hole(eta);
    let mut at = |t: f64| {
        while e.time() < t - 0.5 * e.dt() {
            e.step().unwrap();
        }
        centre_x(&e)
    };
    let (x2, x6) = (at(2.0), at(6.0));
    (x6 - x2) / 4.0
}

#[test]
fn a_boosted_kerr_schild_hole_moves_along_its_boost() {
    let (weak, strong) = (speed(0.25), speed(3.0));
    println!("coordinate speed from t = 2 to 6: {weak:.4} at eta = 0.25, {strong:.4} at eta = 3 (v = {V})");
    assert!(
        strong > 0.2 * V && weak < V,
        "speeds {weak}, {strong} outside (0.2 v, v)"
    );
    assert!(
        weak > 1.2 * strong,
        "weaker damping should let the hole move faster: {weak} vs {strong}"
    );
}
