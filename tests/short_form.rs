//! The short form of `constraint!`: one expression of the standard CCZ4 fields, a kernel
//! handle, checked against the full form (the CCZ4 Hamiltonian constraint of `gr-core`, whose
//! H is the same expression with Λ = 0) on the shared random state and on a black hole.

use std::path::PathBuf;

use gr::core::ccz4::{Ccz4Metric, Ricci};
use gr::core::{grtl, Boxes, Kernel, CCZ4_VARS};
use ndarray::{s, Array5};

const DX: f64 = 1.0 / 16.0;

fn random_state() -> Boxes {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/random_state/random_state.dat");
    grtl::read(&p, 16).unwrap()
}

/// `max |a − b| / max |b|`.
fn rel_max(a: &Array5<f64>, b: &Array5<f64>) -> f64 {
    let d = (a - b).iter().fold(0.0_f64, |m, v| m.max(v.abs()));
    d / b.iter().fold(0.0_f64, |m, v| m.max(v.abs()))
}

#[test]
fn the_short_form_is_the_hamiltonian_constraint_of_the_full_form() {
    let ham = gr::constraint!(R + 2/3 K^2 - A_kl A^kl);
    let info = ham.info();
    assert_eq!(info.outputs, &["C"]);
    assert_eq!(info.inputs, &CCZ4_VARS[..info.inputs.len()]);
    assert!(info.params.is_empty());
    let boxes = random_state();
    let short = ham.forward(&boxes, DX).unwrap();
    let full = Kernel::of::<Ccz4Metric>().forward(&boxes, DX).unwrap();
    let h = full.slice(s![.., 0..1, .., .., ..]).to_owned();
    assert_eq!(short.shape(), h.shape());
    let e = rel_max(&short, &h);
    println!("short form vs Ccz4Metric's Ham: {e:e} of max |H|");
    assert!(e < 1e-14, "{e:e}");
    // The same through the CCZ4 entry point of the library.
    let c = gr::core::ccz4::constraints(&boxes, DX, Ricci::Metric, 0.0).unwrap();
    assert_eq!(c.slice(s![.., 0..1, .., .., ..]), h);
}

#[test]
fn the_short_form_reads_the_ricci_tensor_and_every_field() {
    // R = h^ij R_ij, and the fields the short form declares beyond the constraints' are
    // readable (here Theta and the lapse).
    let trace = gr::constraint!(chi h^ij R_ij - R + Theta lapse);
    let boxes = random_state();
    let t = trace.forward(&boxes, DX).unwrap();
    let theta = boxes.var_index("Theta").unwrap();
    let lapse = boxes.var_index("lapse").unwrap();
    let want = Array5::from_shape_fn(t.raw_dim(), |(b, _, x, y, z)| {
        boxes.data[[b, theta, x + 2, y + 2, z + 2]] * boxes.data[[b, lapse, x + 2, y + 2, z + 2]]
    });
    let e = rel_max(&t, &want);
    println!("chi h^ij R_ij - R + Theta lapse vs Theta lapse: {e:e}");
    assert!(e < 1e-10, "{e:e}");
}

#[test]
fn the_short_form_validates_its_inputs_unless_unchecked() {
    let ham = gr::constraint!(R + 2/3 K^2 - A_kl A^kl);
    let mut boxes = random_state();
    let chi = boxes.var_index("chi").unwrap();
    boxes.data[[1, chi, 3, 4, 5]] = -0.5;
    let e = ham.forward(&boxes, DX).unwrap_err();
    assert!(e.to_string().contains("chi"), "{e}");
    assert!(ham.call().unchecked().forward(&boxes, DX).is_ok());
}
