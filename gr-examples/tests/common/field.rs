//! CCZ4 states with the scalar field's variables added, for the scalar-field tests.

use std::path::Path;

use gr_core::{grtl, Boxes, CCZ4_VARS};
use gr_examples::scalar_field::FIELD_VARS;
use ndarray::{concatenate, Array5, Axis};

/// The shared random state: 2 boxes of 16³, a strongly non-flat χ and h_ij.
pub fn random_state() -> Boxes {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data/random_state/random_state.dat");
    grtl::read(&path, 16).expect("the shared random state")
}

/// `ccz4` (its 25 variables) with φ and Π added after them: `field(box, v, x)` is φ for
/// `v = 0` and Π for `v = 1` at the point `x` = index · `dx` of box `box`.
pub fn with_field(ccz4: &Boxes, dx: f64, field: impl Fn(usize, usize, [f64; 3]) -> f64) -> Boxes {
    let (nb, n) = (ccz4.n_boxes(), ccz4.n());
    let values = Array5::from_shape_fn((nb, 2, n, n, n), |(b, v, i, j, k)| {
        field(b, v, [i, j, k].map(|c| c as f64 * dx))
    });
    let data = concatenate(Axis(1), &[ccz4.data.view(), values.view()]).unwrap();
    let vars = CCZ4_VARS
        .iter()
        .chain(FIELD_VARS.iter())
        .map(|s| s.to_string())
        .collect();
    Boxes::new(data, vars).unwrap()
}
