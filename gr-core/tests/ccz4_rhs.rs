//! The CCZ4 and BSSN right-hand sides of the DSL against GRTeclyn's own
//! (`shared/data/grteclyn/rhs/`: `CCZ4RHS<MovingPunctureGauge, FourthOrderDerivatives>::compute`
//! on `random_state.dat`, advection and dissipation on), pointwise, every variable.

use gr_core::ccz4_rhs::{self, Formulation};
use gr_core::{grtl, npy, Boxes, CCZ4_VARS};
use ndarray::{Array5, ArrayD, Axis};

const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data/");

/// The parameters of `rhs_meta.json` (both formulations: BSSN has κ = 0).
fn params(formulation: Formulation) -> Vec<(&'static str, f64)> {
    let kappa = |v: f64| {
        if formulation == Formulation::Ccz4 {
            v
        } else {
            0.0
        }
    };
    vec![
        ("kappa1", kappa(0.1)),
        ("kappa2", 0.0),
        ("kappa3", kappa(1.0)),
        ("covariantZ4", 1.0),
        ("lapse_advec_coeff", 1.0),
        ("lapse_power", 1.0),
        ("lapse_coeff", 2.0),
        ("shift_Gamma_coeff", 0.75),
        ("shift_advec_coeff", 1.0),
        ("eta", 1.0),
        ("sigma", 0.3),
        ("cosmological_constant", 0.0),
    ]
}

fn random_state() -> Boxes {
    grtl::read(
        std::path::Path::new(&format!("{DATA}random_state/random_state.dat")),
        16,
    )
    .unwrap()
}

/// Per variable, max |ours − golden| / max |golden| (ours: axes box, variable, x, y, z; the
/// golden: box, x, y, z, variable), and the golden's max |rhs|.
fn rel_errors(ours: &Array5<f64>, golden: &ArrayD<f64>) -> Vec<(f64, f64)> {
    let g = golden
        .view()
        .permuted_axes(ndarray::IxDyn(&[0, 4, 1, 2, 3]));
    assert_eq!(ours.shape(), g.shape(), "shape of the right-hand side");
    (0..ours.shape()[1])
        .map(|v| {
            let (o, gv) = (ours.index_axis(Axis(1), v), g.index_axis(Axis(1), v));
            let num = o
                .iter()
                .zip(gv.iter())
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            let den = gv.iter().map(|b| b.abs()).fold(0.0, f64::max);
            (num / den, den)
        })
        .collect()
}

fn check(formulation: Formulation, golden: &str) {
    let boxes = random_state();
    let ours = ccz4_rhs::rhs(&boxes, 0.0625, formulation, &params(formulation)).unwrap();
    let g = npy::read_f64(std::path::Path::new(&format!(
        "{DATA}grteclyn/rhs/{golden}"
    )))
    .unwrap();
    let errs = rel_errors(&ours, &g);
    let worst = errs
        .iter()
        .zip(CCZ4_VARS)
        .map(|(&(e, m), v)| format!("{v} {e:.1e} (max {m:.2e})"))
        .collect::<Vec<_>>()
        .join(", ");
    println!("{formulation:?}: {worst}");
    for ((e, _), v) in errs.iter().zip(CCZ4_VARS) {
        assert!(
            *e <= 1e-12,
            "{formulation:?} rhs of {v}: relative error {e:e} > 1e-12 ({worst})"
        );
    }
}

#[test]
fn ccz4_rhs_equals_grteclyn_pointwise() {
    check(Formulation::Ccz4, "random_state_rhs_ccz4.npy");
}

#[test]
fn bssn_rhs_equals_grteclyn_pointwise() {
    check(Formulation::Bssn, "random_state_rhs_bssn.npy");
}
