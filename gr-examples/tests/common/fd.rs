//! Central finite differences of a loss of boxes against its gradient by the generated
//! adjoint, shared by the adjoint tests.

use gr_core::rng::SplitMix64;
use gr_core::Boxes;
use ndarray::Array5;

/// Checks `grad` (dL/d(data) of `loss`) against central differences at 20 random entries:
/// half in one of `favoured` variables, the rest in any of `read`, step `1e-5 · max(|x|, 0.1)`.
/// Each |fd − grad| must be below `1e-6 · max |grad|`; returns the worst ratio.
pub fn check_central_fd(
    boxes: &mut Boxes,
    loss: impl Fn(&Boxes) -> f64,
    grad: &Array5<f64>,
    favoured: &[usize],
    read: &[usize],
    rng: &mut SplitMix64,
) -> f64 {
    assert_eq!(grad.shape(), boxes.data.shape());
    let max = grad.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
    assert!(max > 0.0, "the gradient is zero");
    let s = boxes.data.shape().to_vec();
    let mut worst = 0.0_f64;
    for t in 0..20 {
        let v = if t % 2 == 0 {
            favoured[rng.below(favoured.len())]
        } else {
            read[rng.below(read.len())]
        };
        let idx = [
            rng.below(s[0]),
            v,
            rng.below(s[2]),
            rng.below(s[3]),
            rng.below(s[4]),
        ];
        let x0 = boxes.data[idx];
        let h = 1e-5 * x0.abs().max(0.1);
        boxes.data[idx] = x0 + h;
        let lp = loss(boxes);
        boxes.data[idx] = x0 - h;
        let lm = loss(boxes);
        boxes.data[idx] = x0;
        let fd = (lp - lm) / (2.0 * h);
        let err = (fd - grad[idx]).abs() / max;
        worst = worst.max(err);
        assert!(
            err < 1e-6,
            "{idx:?} ({}): adjoint {} vs FD {fd}: {err:e} of max |grad|",
            boxes.vars[idx[1]],
            grad[idx]
        );
    }
    worst
}
