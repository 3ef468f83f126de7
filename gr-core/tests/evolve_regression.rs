//! GRTeclyn's own regression test (`shared/data/grteclyn/regression/`, see its README): the
//! Bowen–York binary of `params_test.txt` on 32 × 32 × 16 cells with Sommerfeld faces and a
//! reflective low z face, its initial data (`plt00000`) and its state after 8 RK4 steps
//! (`plt00008`), every one of the 25 variables at every cell, boundaries included. GRTeclyn's
//! CI compares with AMReX's `fcompare` and allows 1e-10 absolute or relative error (max norm,
//! relative to the variable's largest magnitude) against its stored plotfile; these tests ask
//! for both.

use std::path::Path;

use gr_core::ccz4_rhs::{rhs_kernel, Formulation};
use gr_core::evolve::{Boundaries, Boundary, Evolution, Fixes, Setup, UniformGrid};
use gr_core::initial_data::{BoostedPuncture, BowenYorkBinary};
use gr_core::{plotfile, Hierarchy, CCZ4_VARS};

const DATA: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/data/grteclyn/regression/"
);

/// The setup of `params_test.txt`, transcribed by hand (the `gr evolve` tests read the file).
fn setup() -> Setup {
    let grid = UniformGrid::new([32, 32, 16], 0.25, [0.0; 3], 16).unwrap();
    let s = Boundary::Sommerfeld;
    let boundaries = Boundaries {
        lo: [s, s, Boundary::Reflective],
        hi: [s, s, s],
        center: [4.0, 4.0, 0.0],
        asymptotic: Boundaries::flat_space_asymptotics(),
    };
    let mut rhs = rhs_kernel(Formulation::Ccz4).call();
    for (name, value) in [
        ("lapse_advec_coeff", 1.0),
        ("lapse_coeff", 2.0),
        ("lapse_power", 1.0),
        ("shift_advec_coeff", 1.0),
        ("shift_Gamma_coeff", 0.75),
        ("eta", 1.0),
        ("kappa1", 0.1),
        ("kappa2", 0.0),
        ("kappa3", 1.0),
        ("covariantZ4", 1.0),
        ("sigma", 0.5),
    ] {
        rhs = rhs.param(name, value).unwrap();
    }
    Setup {
        grid,
        boundaries,
        fixes: Fixes::default(),
        rhs,
        dt_multiplier: 0.25,
    }
}

fn binary() -> BowenYorkBinary {
    let bh = |x: f64, py: f64| BoostedPuncture {
        mass: 0.5,
        center: [4.0 + x, 4.0, 0.0],
        momentum: [0.0, py, 0.0],
    };
    BowenYorkBinary::new(vec![bh(-2.0, -0.1), bh(2.0, 0.1)]).unwrap()
}

/// Per variable, AMReX `fcompare`'s errors (its default max norm): the absolute error
/// max |ours − theirs| over every cell of level 0, and the relative error, that over
/// max |theirs|.
fn worst(ours: &Hierarchy, theirs: &Hierarchy) -> Vec<(&'static str, f64, f64)> {
    let (a, b) = (&ours.levels[0], &theirs.levels[0]);
    assert_eq!(a.domain, b.domain);
    CCZ4_VARS
        .iter()
        .map(|name| {
            let (va, vb) = (
                ours.var_index(name).unwrap(),
                theirs.var_index(name).unwrap(),
            );
            let (mut abs, mut norm) = (0.0f64, 0.0f64);
            for p in &b.patches {
                for ((i, j, k), &y) in p.data.index_axis(ndarray::Axis(0), vb).indexed_iter() {
                    let c = [i, j, k].map(|v| v as i64);
                    let c = std::array::from_fn(|d| c[d] + p.bx.lo[d]);
                    let x = a.get(va, c).expect("our level covers the domain");
                    abs = abs.max((x - y).abs());
                    norm = norm.max(y.abs());
                }
            }
            (*name, abs, if norm > 0.0 { abs / norm } else { abs })
        })
        .collect()
}

fn assert_matches(ours: &Hierarchy, file: &str) {
    let theirs = plotfile::read(&Path::new(DATA).join(file)).unwrap();
    let w = worst(ours, &theirs);
    for (name, abs, rel) in &w {
        println!("{file} {name:>7}: absolute error {abs:.2e}, relative error {rel:.2e}");
    }
    let bad: Vec<_> = w
        .iter()
        .filter(|(_, abs, rel)| *abs > 1e-10 || *rel > 1e-10)
        .collect();
    assert!(
        bad.is_empty(),
        "{file}: beyond 1e-10 (absolute or relative): {bad:?}"
    );
}

#[test]
fn initial_data_is_plt00000() {
    let evolution = Evolution::from_initial_data(setup(), &binary()).unwrap();
    assert_matches(&evolution.to_hierarchy().unwrap(), "plt00000");
}

#[test]
fn eight_steps_are_plt00008() {
    let mut evolution = Evolution::from_initial_data(setup(), &binary()).unwrap();
    for _ in 0..8 {
        evolution.step().unwrap();
    }
    assert!((evolution.time() - 0.5).abs() < 1e-15);
    assert_matches(&evolution.to_hierarchy().unwrap(), "plt00008");
}
