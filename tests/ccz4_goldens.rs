//! Whole-kernel oracle: the CCZ4 constraints of the DSL against the golden H and M_i of an
//! independent implementation (`../shared/data/`, `grchombo_ref`), for both Ricci variants.

use std::path::PathBuf;

use gr::core::ccz4::{self, Ricci};
use gr::core::{grtl, npy};
use ndarray::{Array5, ArrayD, Axis};

fn data(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data")
        .join(rel)
}

/// max |ours − golden| / max |golden| for each of Ham, Mom1, Mom2, Mom3 over all boxes;
/// `ours` has axes (box, comp, x, y, z), the golden (box, x, y, z, comp).
pub fn rel_errors(ours: &Array5<f64>, golden: &ArrayD<f64>) -> [f64; 4] {
    assert_eq!(golden.ndim(), 5);
    let g = golden
        .view()
        .permuted_axes(ndarray::IxDyn(&[0, 4, 1, 2, 3]));
    assert_eq!(ours.shape(), g.shape());
    let mut r = [0.0; 4];
    for (c, r) in r.iter_mut().enumerate() {
        let o = ours.index_axis(Axis(1), c);
        let gc = g.index_axis(Axis(1), c);
        let num = o
            .iter()
            .zip(gc.iter())
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        let den = gc.iter().map(|b| b.abs()).fold(0.0, f64::max);
        *r = num / den;
    }
    r
}

fn check(file: &str, n: usize, dx: f64, golden: &str, ricci: Ricci, tol: f64) {
    let boxes = grtl::read(&data(file), n).unwrap();
    let ours = ccz4::constraints(&boxes, dx, ricci, 0.0).unwrap();
    let g = npy::read_f64(&data(golden)).unwrap();
    let r = rel_errors(&ours, &g);
    for (name, e) in ["Ham", "Mom1", "Mom2", "Mom3"].iter().zip(r) {
        assert!(
            e <= tol,
            "{file} {ricci:?} {name}: relative error {e:e} > {tol:e}"
        );
    }
}

#[test]
fn random_state_metric_ricci() {
    check(
        "random_state/random_state.dat",
        16,
        1.0 / 16.0,
        "random_state/random_state_constraints_metric.npy",
        Ricci::Metric,
        1e-12,
    );
}

#[test]
fn random_state_evolved_ricci() {
    check(
        "random_state/random_state.dat",
        16,
        1.0 / 16.0,
        "random_state/random_state_constraints_evolved.npy",
        Ricci::Evolved,
        1e-12,
    );
}

#[test]
fn graph_slice_metric_ricci() {
    check(
        "graph_slice/graph_slice_7.dat",
        7,
        1.0 / 16.0,
        "graph_slice/graph_slice_7_constraints_metric.npy",
        Ricci::Metric,
        1e-11,
    );
}

#[test]
fn graph_slice_evolved_ricci() {
    check(
        "graph_slice/graph_slice_7.dat",
        7,
        1.0 / 16.0,
        "graph_slice/graph_slice_7_constraints_evolved.npy",
        Ricci::Evolved,
        1e-11,
    );
}
