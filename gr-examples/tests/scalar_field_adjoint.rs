//! The scalar-field matter kernel, written outside gr-core, gets its reverse-mode adjoint from
//! the DSL with no extra code: the gradient of a loss of its outputs by [`cpu::adjoint`]
//! passes central finite differences, and the same kernel runs as one node of the tape.

use gr_core::rng::SplitMix64 as Rng;
use gr_core::tape::Tape;
use gr_core::{cpu, Boxes};
use gr_examples::scalar_field::ScalarFieldMatter;
use ndarray::Array5;

#[path = "common/fd.rs"]
mod fd;
#[path = "common/field.rs"]
mod field;

const DX: f64 = 1.0 / 16.0;
/// The field's mass (a non-zero potential, so that φ enters ρ undifferentiated too).
const MASS: f64 = 0.8;

/// The shared random state (2 boxes of 16³, a strongly non-flat χ and h_ij) with a smooth
/// scalar field φ, Π added after the 25 CCZ4 variables.
fn state() -> Boxes {
    field::with_field(&field::random_state(), DX, |b, v, x| {
        let ph = 2.1 * x[0] - 1.3 * x[1] + 0.7 * x[2] + b as f64;
        if v == 0 {
            0.3 * ph.sin() + 0.1 * (3.0 * x[1]).cos()
        } else {
            0.5 * ph.cos() - 0.2 * x[2]
        }
    })
}

/// L = Σ over the interior points of ρ² + S_1² + S_2² + S_3².
fn loss(boxes: &Boxes) -> f64 {
    cpu::forward::<ScalarFieldMatter>(boxes, DX, &[MASS])
        .unwrap()
        .iter()
        .map(|v| v * v)
        .sum()
}

/// dL/d(input) by the generated adjoint: cotangent 2·(ρ, S_i).
fn gradient(boxes: &Boxes) -> Array5<f64> {
    let out = cpu::forward::<ScalarFieldMatter>(boxes, DX, &[MASS]).unwrap();
    cpu::adjoint::<ScalarFieldMatter>(boxes, DX, &[MASS], out.mapv(|v| 2.0 * v).view()).unwrap()
}

#[test]
fn adjoint_of_a_loss_of_rho_and_s_passes_central_finite_differences() {
    let mut boxes = state();
    let grad = gradient(&boxes);
    let vars = boxes.vars.clone();
    let var = |name: &str| vars.iter().position(|v| v == name).unwrap();
    // The inputs that enter ρ and S_i: χ, h_ij, φ and Π; K, A_ij and Γ^i are declared but
    // unused, so their gradient is exactly zero.
    let entering: Vec<usize> = ["chi", "h11", "h12", "h13", "h22", "h23", "h33", "phi", "Pi"]
        .iter()
        .map(|n| var(n))
        .collect();
    for name in [
        "K", "A11", "A23", "Gamma1", "Gamma3", "lapse", "shift2", "B1",
    ] {
        let v = var(name);
        assert!(
            grad.slice(ndarray::s![.., v, .., .., ..])
                .iter()
                .all(|&g| g == 0.0),
            "{name}"
        );
    }
    // Half of the entries in φ and Π, the rest in any variable the kernel reads.
    let fields = [var("phi"), var("Pi")];
    let mut rng = Rng(0x005C_A1A7);
    let worst = fd::check_central_fd(&mut boxes, loss, &grad, &fields, &entering, &mut rng);
    println!("scalar field: central FD at 20 entries: max |fd - grad| / max |grad| = {worst:e}");
}

#[test]
fn the_matter_kernel_is_a_tape_node_with_the_same_gradient() {
    let boxes = state();
    let direct = gradient(&boxes);
    let mut tape = Tape::new();
    let x = tape.input_boxes(boxes.clone(), true).unwrap();
    let out = tape
        .constraint::<ScalarFieldMatter>(x, DX, &[MASS])
        .unwrap();
    assert_eq!(
        tape.names(out).unwrap().unwrap(),
        &["rho", "S1", "S2", "S3"]
    );
    let sq = tape.square(out).unwrap();
    let l = tape.sum(sq).unwrap();
    let lv = tape.scalar(l).unwrap();
    assert!(((lv - loss(&boxes)) / lv).abs() < 1e-14);
    let grads = tape.backward(l).unwrap();
    assert_eq!(grads.get(x).unwrap(), &direct.into_dyn());
}
