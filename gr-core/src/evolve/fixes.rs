//! The algebraic fixes an evolution applies to its state between steps and stages (GRTeclyn's
//! `TraceARemoval` and `PositiveChiAndAlpha`, and a unit-determinant projection), each
//! switchable.

use rayon::prelude::*;

use crate::boxes::{var_indices, Boxes};
use crate::error::Result;

/// Which fixes to apply; the default is GRTeclyn's `BinaryBH` example (trace-free `A_ij`,
/// floors `χ, α ≥ 10⁻⁴`, no determinant projection).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Fixes {
    /// `A_ij ← A_ij − h_ij h^kl A_kl / 3` (`TraceARemoval`).
    pub trace_free_a: bool,
    /// `h_ij ← h_ij / det(h)^{1/3}` and `A_ij ← A_ij / det(h)^{1/3}` (not in GRTeclyn; the
    /// usual projection of BSSN codes, applied before the trace removal).
    pub unit_det_h: bool,
    /// `χ ← max(χ, min_chi)` (`PositiveChiAndAlpha`, GRTeclyn's `min_chi`); `None`: no floor.
    pub min_chi: Option<f64>,
    /// `α ← max(α, min_lapse)` (GRTeclyn's `min_lapse`); `None`: no floor.
    pub min_lapse: Option<f64>,
}

impl Default for Fixes {
    fn default() -> Self {
        Fixes {
            trace_free_a: true,
            unit_det_h: false,
            min_chi: Some(1e-4),
            min_lapse: Some(1e-4),
        }
    }
}

impl Fixes {
    /// Only the tensor fixes (what GRTeclyn applies after each RK stage).
    #[must_use]
    pub fn tensors_only(self) -> Self {
        Fixes {
            min_chi: None,
            min_lapse: None,
            ..self
        }
    }

    /// No fixes at all.
    #[must_use]
    pub fn none() -> Self {
        Fixes {
            trace_free_a: false,
            unit_det_h: false,
            min_chi: None,
            min_lapse: None,
        }
    }
}

/// The indices of the variables the fixes touch in a state.
#[derive(Clone, Copy, Debug)]
pub(crate) struct FixVars {
    h: [usize; 6],
    a: [usize; 6],
    chi: usize,
    lapse: usize,
}

impl FixVars {
    /// Looks the variables up in `boxes`.
    pub(crate) fn find(boxes: &Boxes) -> Result<Self> {
        let find = |name: &str| -> Result<usize> {
            Ok(var_indices(&boxes.vars, &[name], "the evolution's fixes")?[0])
        };
        let sym = |t: &str| -> Result<[usize; 6]> {
            let mut out = [0; 6];
            for (o, c) in out.iter_mut().zip(["11", "12", "13", "22", "23", "33"]) {
                *o = find(&format!("{t}{c}"))?;
            }
            Ok(out)
        };
        Ok(FixVars {
            h: sym("h")?,
            a: sym("A")?,
            chi: find("chi")?,
            lapse: find("lapse")?,
        })
    }
}

/// Trace removal (and the determinant projection if asked) at one point: `v` holds `h` then
/// `A`, each in the order 11, 12, 13, 22, 23, 33.
fn fix_tensors(fixes: &Fixes, v: &mut [f64; 12]) {
    if fixes.unit_det_h {
        let h: [f64; 6] = std::array::from_fn(|c| v[c]);
        let s = det_and_inverse(&h).0.cbrt().recip();
        v.iter_mut().for_each(|x| *x *= s);
    }
    if fixes.trace_free_a {
        let h: [f64; 6] = std::array::from_fn(|c| v[c]);
        let (_, inv) = det_and_inverse(&h);
        let trace: f64 = (0..6).map(|c| WEIGHT[c] * inv[c] * v[6 + c]).sum();
        for c in 0..6 {
            v[6 + c] -= h[c] * trace / 3.0;
        }
    }
}

/// The weight of stored symmetric component `c` (11, 12, 13, 22, 23, 33) in a full
/// contraction: 1 on the diagonal, 2 off it.
const WEIGHT: [f64; 6] = [1.0, 2.0, 2.0, 1.0, 2.0, 1.0];
/// The (row, column) of stored component `c`.
const ENTRY: [(usize, usize); 6] = [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)];

/// The determinant and the inverse (stored components) of a symmetric matrix.
fn det_and_inverse(h: &[f64; 6]) -> (f64, [f64; 6]) {
    let d = h[0] * (h[3] * h[5] - h[4] * h[4]) - h[1] * (h[1] * h[5] - h[4] * h[2])
        + h[2] * (h[1] * h[4] - h[3] * h[2]);
    let inv = [
        (h[3] * h[5] - h[4] * h[4]) / d,
        (h[2] * h[4] - h[1] * h[5]) / d,
        (h[1] * h[4] - h[2] * h[3]) / d,
        (h[0] * h[5] - h[2] * h[2]) / d,
        (h[1] * h[2] - h[0] * h[4]) / d,
        (h[0] * h[3] - h[1] * h[1]) / d,
    ];
    (d, inv)
}

/// The full 3×3 matrix of stored symmetric components.
fn full(c: &[f64; 6]) -> [[f64; 3]; 3] {
    let mut m = [[0.0; 3]; 3];
    for (k, &(i, j)) in ENTRY.iter().enumerate() {
        m[i][j] = c[k];
        m[j][i] = c[k];
    }
    m
}

/// Reverse mode of [`fix_tensors`]: `bar` holds the cotangents of its outputs (`h` then `A`)
/// and becomes those of its inputs `x`.
fn fix_tensors_adjoint(fixes: &Fixes, x: &[f64; 12], bar: &mut [f64; 12]) {
    let h0: [f64; 6] = std::array::from_fn(|c| x[c]);
    let (det0, inv0) = det_and_inverse(&h0);
    let s = if fixes.unit_det_h {
        det0.cbrt().recip()
    } else {
        1.0
    };
    let h1: [f64; 6] = std::array::from_fn(|c| s * x[c]);
    let a1: [f64; 6] = std::array::from_fn(|c| s * x[6 + c]);
    if fixes.trace_free_a {
        // A2 = A1 − h1 τ/3, τ = Σ w_c H_c A1_c with H = h1⁻¹.
        let (_, inv) = det_and_inverse(&h1);
        let tau: f64 = (0..6).map(|c| WEIGHT[c] * inv[c] * a1[c]).sum();
        let tau_bar: f64 = -(0..6).map(|c| bar[6 + c] * h1[c]).sum::<f64>() / 3.0;
        for c in 0..6 {
            bar[c] -= tau / 3.0 * bar[6 + c];
            bar[6 + c] += tau_bar * WEIGHT[c] * inv[c];
        }
        // Through H = h1⁻¹: h̄1 += −H (τ̄ A1) H (full matrices), stored with weights.
        let (hf, af) = (full(&inv), full(&a1));
        for (c, &(i, j)) in ENTRY.iter().enumerate() {
            let mut m = 0.0;
            for k in 0..3 {
                for l in 0..3 {
                    m += hf[i][k] * af[k][l] * hf[l][j];
                }
            }
            bar[c] -= tau_bar * m * WEIGHT[c];
        }
    }
    if fixes.unit_det_h {
        // h1 = s h0, A1 = s A0, s = det(h0)^(-1/3): ∂s/∂h0_c = −s/3 · w_c H0_c.
        let s_bar: f64 = (0..12).map(|c| bar[c] * x[c]).sum();
        bar.iter_mut().for_each(|b| *b *= s);
        for c in 0..6 {
            bar[c] -= s_bar * s / 3.0 * WEIGHT[c] * inv0[c];
        }
    }
}

impl Fixes {
    /// Reverse mode of [`Fixes::apply`]: `bar` holds the cotangents of the fixed state at
    /// the valid cells and becomes those of the state `x` the fixes were applied to.
    pub(crate) fn apply_adjoint(&self, x: &Boxes, bar: &mut Boxes, vars: &FixVars, ghost: usize) {
        let tensors = self.trace_free_a || self.unit_det_h;
        let n = x.n();
        let n3 = n * n * n;
        let box_len = x.vars.len() * n3;
        let (Some(xs), Some(bs)) = (x.data.as_slice(), bar.data.as_slice_mut()) else {
            unreachable!("the evolution keeps its states and cotangents in standard layout");
        };
        let comps: [usize; 12] =
            std::array::from_fn(|c| if c < 6 { vars.h[c] } else { vars.a[c - 6] } * n3);
        let floors = [(vars.chi, self.min_chi), (vars.lapse, self.min_lapse)];
        bs.par_chunks_mut(box_len.max(1))
            .zip(xs.par_chunks(box_len.max(1)))
            .for_each(|(b, xb)| {
                for i in ghost..n - ghost {
                    for j in ghost..n - ghost {
                        let row = (i * n + j) * n;
                        for k in row + ghost..row + n - ghost {
                            if tensors {
                                let xv: [f64; 12] = std::array::from_fn(|c| xb[comps[c] + k]);
                                let mut v: [f64; 12] = std::array::from_fn(|c| b[comps[c] + k]);
                                fix_tensors_adjoint(self, &xv, &mut v);
                                for (c, y) in v.into_iter().enumerate() {
                                    b[comps[c] + k] = y;
                                }
                            }
                            for &(idx, floor) in &floors {
                                if let Some(f) = floor {
                                    if xb[idx * n3 + k] < f {
                                        b[idx * n3 + k] = 0.0;
                                    }
                                }
                            }
                        }
                    }
                }
            });
    }

    /// Applies the fixes to the cells of every box of `boxes` that lie `ghost` or more cells
    /// from its faces (the valid cells), in parallel over boxes.
    pub(crate) fn apply(&self, boxes: &mut Boxes, vars: &FixVars, ghost: usize) {
        let tensors = self.trace_free_a || self.unit_det_h;
        if !tensors && self.min_chi.is_none() && self.min_lapse.is_none() {
            return;
        }
        let n = boxes.n();
        let n3 = n * n * n;
        let box_len = boxes.vars.len() * n3;
        let Some(data) = boxes.data.as_slice_mut() else {
            unreachable!("the evolution keeps its states in standard layout");
        };
        let comps: [usize; 12] =
            std::array::from_fn(|c| if c < 6 { vars.h[c] } else { vars.a[c - 6] } * n3);
        let floors = [(vars.chi, self.min_chi), (vars.lapse, self.min_lapse)];
        data.par_chunks_mut(box_len.max(1)).for_each(|b| {
            for i in ghost..n - ghost {
                for j in ghost..n - ghost {
                    let row = (i * n + j) * n;
                    for k in row + ghost..row + n - ghost {
                        if tensors {
                            let mut v: [f64; 12] = std::array::from_fn(|c| b[comps[c] + k]);
                            fix_tensors(self, &mut v);
                            for (c, x) in v.into_iter().enumerate() {
                                b[comps[c] + k] = x;
                            }
                        }
                        for &(idx, floor) in &floors {
                            // Not `f64::max`, which would turn a NaN into the floor and hide it.
                            if let Some(f) = floor {
                                let x = &mut b[idx * n3 + k];
                                if *x < f {
                                    *x = f;
                                }
                            }
                        }
                    }
                }
            }
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;

    /// The adjoint of the tensor fixes against central differences of the fixes, for every
    /// input and a random output cotangent, with and without the determinant projection.
    #[test]
    fn tensor_fix_adjoint_matches_differences() {
        let mut rng = SplitMix64(3);
        for unit_det_h in [false, true] {
            let fixes = Fixes {
                unit_det_h,
                ..Fixes::default()
            };
            let mut x = [0.0; 12];
            for (c, v) in x.iter_mut().enumerate() {
                let diag = matches!(c, 0 | 3 | 5);
                *v = if diag { 1.0 } else { 0.0 } + rng.uniform(-0.2, 0.2);
            }
            let bar: [f64; 12] = std::array::from_fn(|_| rng.uniform(-1.0, 1.0));
            let mut grad = bar;
            fix_tensors_adjoint(&fixes, &x, &mut grad);
            for i in 0..12 {
                let f = |e: f64| {
                    let mut v = x;
                    v[i] += e;
                    fix_tensors(&fixes, &mut v);
                    v.iter().zip(&bar).map(|(a, b)| a * b).sum::<f64>()
                };
                let h = 1e-5;
                let fd = (f(h) - f(-h)) / (2.0 * h);
                assert!(
                    (fd - grad[i]).abs() < 1e-8,
                    "unit_det_h {unit_det_h}, input {i}: adjoint {} vs differences {fd}",
                    grad[i]
                );
            }
        }
    }
}
