//! The algebraic fixes an evolution applies to its state between steps and stages (GRTeclyn's
//! `TraceARemoval` and `PositiveChiAndAlpha`, and a unit-determinant projection), each
//! switchable.

use ndarray::{Axis, Zip};
use rayon::prelude::*;

use crate::boxes::Boxes;
use crate::error::{GrError, Result};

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
        let find = |name: &str| {
            boxes.var_index(name).ok_or_else(|| GrError::MissingField {
                kernel: "the evolution's fixes".into(),
                field: name.into(),
                available: boxes.vars.join(", "),
            })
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
    let det = |h: &[f64]| {
        h[0] * (h[3] * h[5] - h[4] * h[4]) - h[1] * (h[1] * h[5] - h[4] * h[2])
            + h[2] * (h[1] * h[4] - h[3] * h[2])
    };
    if fixes.unit_det_h {
        let s = det(&v[..6]).cbrt().recip();
        v.iter_mut().for_each(|x| *x *= s);
    }
    if fixes.trace_free_a {
        let h: [f64; 6] = std::array::from_fn(|c| v[c]);
        let d = det(&h);
        // The inverse metric (cofactors over the determinant).
        let inv = [
            (h[3] * h[5] - h[4] * h[4]) / d,
            (h[2] * h[4] - h[1] * h[5]) / d,
            (h[1] * h[4] - h[2] * h[3]) / d,
            (h[0] * h[5] - h[2] * h[2]) / d,
            (h[1] * h[2] - h[0] * h[4]) / d,
            (h[0] * h[3] - h[1] * h[1]) / d,
        ];
        let a = &v[6..];
        let trace = inv[0] * a[0]
            + inv[3] * a[3]
            + inv[5] * a[5]
            + 2.0 * (inv[1] * a[1] + inv[2] * a[2] + inv[4] * a[4]);
        for c in 0..6 {
            v[6 + c] -= h[c] * trace / 3.0;
        }
    }
}

impl Fixes {
    /// Applies the fixes to the cells of every box of `boxes` that lie `ghost` or more cells
    /// from its faces (the valid cells), in parallel over boxes.
    pub(crate) fn apply(&self, boxes: &mut Boxes, vars: &FixVars, ghost: usize) {
        let tensors = self.trace_free_a || self.unit_det_h;
        if !tensors && self.min_chi.is_none() && self.min_lapse.is_none() {
            return;
        }
        let n = boxes.n();
        let valid = ghost..n - ghost;
        boxes
            .data
            .axis_iter_mut(Axis(0))
            .into_par_iter()
            .for_each(|mut b| {
                let mut b =
                    b.slice_mut(ndarray::s![.., valid.clone(), valid.clone(), valid.clone()]);
                if tensors {
                    let m = b.shape()[1];
                    for i in 0..m {
                        for j in 0..m {
                            for k in 0..m {
                                let mut v = [0.0; 12];
                                for (c, &idx) in vars.h.iter().chain(&vars.a).enumerate() {
                                    v[c] = b[[idx, i, j, k]];
                                }
                                fix_tensors(self, &mut v);
                                for (c, &idx) in vars.h.iter().chain(&vars.a).enumerate() {
                                    b[[idx, i, j, k]] = v[c];
                                }
                            }
                        }
                    }
                }
                for (idx, floor) in [(vars.chi, self.min_chi), (vars.lapse, self.min_lapse)] {
                    if let Some(f) = floor {
                        // Not `f64::max`, which would turn a NaN into the floor and hide it.
                        Zip::from(b.index_axis_mut(Axis(0), idx)).for_each(|x| {
                            if *x < f {
                                *x = f;
                            }
                        });
                    }
                }
            });
    }
}
