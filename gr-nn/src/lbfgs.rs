//! [`Lbfgs`]: limited-memory BFGS with the semantics of `torch.optim.LBFGS` (fixed step or
//! strong-Wolfe line search), on a flat parameter vector and a closure that evaluates the
//! loss and its gradient.

use std::collections::VecDeque;

use ndarray::{arr0, ArrayD, IxDyn};

use crate::adam::flat;
use crate::error::{NnError, Result};
use crate::optim_state::{take_rows, take_scalar, take_vector, StateTensors};

/// The step-length rule of [`Lbfgs`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LineSearch {
    /// The fixed step `lr` (the first iteration ever: `min(1, 1/‖g‖₁)·lr`).
    None,
    /// PyTorch's strong-Wolfe line search (`c1 = 1e-4`, `c2 = 0.9`).
    StrongWolfe,
}

/// Hyper-parameters of [`Lbfgs`]; the defaults are PyTorch's.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LbfgsConfig {
    /// Learning rate (1).
    pub lr: f64,
    /// Iterations per [`Lbfgs::step`] (20).
    pub max_iter: usize,
    /// Function evaluations per step (`None`: `max_iter·5/4`).
    pub max_eval: Option<usize>,
    /// Stop when `max |g| ≤ tolerance_grad` (1e-7).
    pub tolerance_grad: f64,
    /// Stop on a change of loss or parameters below this (1e-9).
    pub tolerance_change: f64,
    /// Correction pairs kept (100).
    pub history_size: usize,
    /// The step-length rule ([`LineSearch::None`]).
    pub line_search: LineSearch,
}

impl Default for LbfgsConfig {
    fn default() -> Self {
        LbfgsConfig {
            lr: 1.0,
            max_iter: 20,
            max_eval: None,
            tolerance_grad: 1e-7,
            tolerance_change: 1e-9,
            history_size: 100,
            line_search: LineSearch::None,
        }
    }
}

/// The state PyTorch keeps between steps.
#[derive(Clone, Debug, PartialEq, Default)]
struct State {
    func_evals: usize,
    n_iter: usize,
    d: Vec<f64>,
    t: f64,
    old_dirs: VecDeque<Vec<f64>>,
    old_stps: VecDeque<Vec<f64>>,
    ro: VecDeque<f64>,
    h_diag: f64,
    prev_flat_grad: Vec<f64>,
    prev_loss: f64,
}

/// The L-BFGS optimiser of `torch.optim.LBFGS`, for `n` parameters.
#[derive(Clone, Debug, PartialEq)]
pub struct Lbfgs {
    config: LbfgsConfig,
    n: usize,
    state: State,
}

/// `Σ a·b`.
fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(a, b)| a * b).sum()
}

/// `max |a|` (0 for an empty vector).
fn max_abs(a: &[f64]) -> f64 {
    a.iter().fold(0.0, |m, v| m.max(v.abs()))
}

/// `x + t·d`.
fn axpy(x: &[f64], t: f64, d: &[f64]) -> Vec<f64> {
    x.iter().zip(d).map(|(x, d)| x + t * d).collect()
}

/// The minimiser of the cubic through `(x1, f1, g1)` and `(x2, f2, g2)`, clamped to `bounds`
/// (default: between the points); the middle of the bounds if the cubic has none.
fn cubic_interpolate(
    (x1, f1, g1): (f64, f64, f64),
    (x2, f2, g2): (f64, f64, f64),
    bounds: Option<(f64, f64)>,
) -> f64 {
    let (lo, hi) = bounds.unwrap_or(if x1 <= x2 { (x1, x2) } else { (x2, x1) });
    let d1 = g1 + g2 - 3.0 * (f1 - f2) / (x1 - x2);
    let d2_square = d1 * d1 - g1 * g2;
    if d2_square >= 0.0 {
        let d2 = d2_square.sqrt();
        let min_pos = if x1 <= x2 {
            x2 - (x2 - x1) * ((g2 + d2 - d1) / (g2 - g1 + 2.0 * d2))
        } else {
            x1 - (x1 - x2) * ((g1 + d2 - d1) / (g1 - g2 + 2.0 * d2))
        };
        min_pos.max(lo).min(hi)
    } else {
        (lo + hi) / 2.0
    }
}

/// A point of the line search: step, loss, gradient, directional derivative.
#[derive(Clone)]
struct Point {
    t: f64,
    f: f64,
    g: Vec<f64>,
    gtd: f64,
}

/// PyTorch's `_strong_wolfe` from `x` along `d` with initial step `t`; `at0` is the point at
/// step 0. Returns the accepted point and the number of evaluations.
fn strong_wolfe<F>(
    eval: &mut F,
    x: &[f64],
    t: f64,
    d: &[f64],
    at0: &Point,
    tolerance_change: f64,
    max_ls: usize,
) -> Result<(Point, usize)>
where
    F: FnMut(&[f64]) -> Result<(f64, Vec<f64>)>,
{
    let (c1, c2) = (1e-4, 0.9);
    let (f, gtd) = (at0.f, at0.gtd);
    let d_norm = max_abs(d);
    let mut probe = |t: f64| -> Result<Point> {
        let (f, g) = eval(&axpy(x, t, d))?;
        let gtd = dot(&g, d);
        Ok(Point { t, f, g, gtd })
    };
    let mut new = probe(t)?;
    let mut evals = 1;
    let mut prev = at0.clone();
    let mut done = false;
    let mut ls_iter = 0;
    let mut bracket: Vec<Point> = Vec::new();
    while ls_iter < max_ls {
        if new.f > f + c1 * new.t * gtd || (ls_iter > 1 && new.f >= prev.f) {
            bracket = vec![prev, new.clone()];
            break;
        }
        if new.gtd.abs() <= -c2 * gtd {
            bracket = vec![new.clone()];
            done = true;
            break;
        }
        if new.gtd >= 0.0 {
            bracket = vec![prev, new.clone()];
            break;
        }
        let min_step = new.t + 0.01 * (new.t - prev.t);
        let max_step = new.t * 10.0;
        let t_next = cubic_interpolate(
            (prev.t, prev.f, prev.gtd),
            (new.t, new.f, new.gtd),
            Some((min_step, max_step)),
        );
        prev = new;
        new = probe(t_next)?;
        evals += 1;
        ls_iter += 1;
    }
    if ls_iter == max_ls {
        // PyTorch leaves the directional derivatives of this bracket unset; the zoom below
        // does not run (ls_iter == max_ls), so they are never read.
        bracket = vec![at0.clone(), new.clone()];
    }
    let mut insuf_progress = false;
    let order = |b: &[Point]| {
        if b[0].f <= b[b.len() - 1].f {
            (0, 1)
        } else {
            (1, 0)
        }
    };
    let (mut low, mut high) = order(&bracket);
    while !done && ls_iter < max_ls {
        let (b0, b1) = (bracket[0].t, bracket[1].t);
        if (b1 - b0).abs() * d_norm < tolerance_change {
            break;
        }
        let mut t = cubic_interpolate(
            (b0, bracket[0].f, bracket[0].gtd),
            (b1, bracket[1].f, bracket[1].gtd),
            None,
        );
        let (bmax, bmin) = (b0.max(b1), b0.min(b1));
        let eps = 0.1 * (bmax - bmin);
        if (bmax - t).min(t - bmin) < eps {
            if insuf_progress || t >= bmax || t <= bmin {
                t = if (t - bmax).abs() < (t - bmin).abs() {
                    bmax - eps
                } else {
                    bmin + eps
                };
                insuf_progress = false;
            } else {
                insuf_progress = true;
            }
        } else {
            insuf_progress = false;
        }
        let p = probe(t)?;
        evals += 1;
        ls_iter += 1;
        if p.f > f + c1 * p.t * gtd || p.f >= bracket[low].f {
            bracket[high] = p;
            (low, high) = order(&bracket);
        } else {
            if p.gtd.abs() <= -c2 * gtd {
                done = true;
            } else if p.gtd * (bracket[high].t - bracket[low].t) >= 0.0 {
                bracket[high] = bracket[low].clone();
            }
            bracket[low] = p;
        }
    }
    Ok((bracket.swap_remove(low), evals))
}

impl Lbfgs {
    /// An optimiser for `n` parameters.
    ///
    /// # Errors
    /// [`NnError::InvalidParameter`] for a non-positive learning rate, zero iterations,
    /// evaluations or history, or negative tolerances.
    pub fn new(config: LbfgsConfig, n: usize) -> Result<Self> {
        if !(config.lr.is_finite() && config.lr > 0.0) {
            return Err(NnError::invalid(
                "L-BFGS lr",
                format!("{}: must be > 0", config.lr),
            ));
        }
        if config.max_iter == 0 || config.history_size == 0 || config.max_eval == Some(0) {
            return Err(NnError::invalid(
                "L-BFGS max_iter, max_eval, history_size",
                format!(
                    "{}, {:?}, {}: each must be at least 1",
                    config.max_iter, config.max_eval, config.history_size
                ),
            ));
        }
        if !(config.tolerance_grad >= 0.0 && config.tolerance_change >= 0.0) {
            return Err(NnError::invalid(
                "L-BFGS tolerances",
                format!(
                    "tolerance_grad {}, tolerance_change {}: must be >= 0",
                    config.tolerance_grad, config.tolerance_change
                ),
            ));
        }
        Ok(Lbfgs {
            config,
            n,
            state: State::default(),
        })
    }

    /// The hyper-parameters.
    #[must_use]
    pub fn config(&self) -> &LbfgsConfig {
        &self.config
    }

    /// Function evaluations so far, over all steps.
    #[must_use]
    pub fn func_evals(&self) -> usize {
        self.state.func_evals
    }

    /// Iterations so far, over all steps.
    #[must_use]
    pub fn iterations(&self) -> usize {
        self.state.n_iter
    }

    /// One `torch.optim.LBFGS.step`: up to `max_iter` iterations from `x` (updated in place).
    /// `eval(x)` returns the loss and its gradient at `x`. Returns the loss at the entry
    /// point (as PyTorch).
    ///
    /// # Errors
    /// [`NnError::Shape`] if `x` or a gradient has another length than the optimiser's;
    /// errors of `eval`.
    pub fn step<F>(&mut self, x: &mut [f64], mut eval: F) -> Result<f64>
    where
        F: FnMut(&[f64]) -> Result<(f64, Vec<f64>)>,
    {
        let n = self.n;
        if x.len() != n {
            return Err(NnError::shape("L-BFGS parameters", &[n], &[x.len()]));
        }
        let mut eval = move |p: &[f64]| -> Result<(f64, Vec<f64>)> {
            let (f, g) = eval(p)?;
            if g.len() != n {
                return Err(NnError::shape("L-BFGS gradient", &[n], &[g.len()]));
            }
            Ok((f, g))
        };
        let c = self.config;
        let max_eval = c.max_eval.unwrap_or(c.max_iter * 5 / 4);
        let st = &mut self.state;
        let (orig_loss, mut flat_grad) = eval(x)?;
        let mut loss = orig_loss;
        let mut current_evals = 1;
        st.func_evals += 1;
        if max_abs(&flat_grad) <= c.tolerance_grad {
            return Ok(orig_loss);
        }
        let mut n_iter = 0;
        while n_iter < c.max_iter {
            n_iter += 1;
            st.n_iter += 1;
            if st.n_iter == 1 {
                st.d = flat_grad.iter().map(|g| -g).collect();
                st.old_dirs.clear();
                st.old_stps.clear();
                st.ro.clear();
                st.h_diag = 1.0;
            } else {
                let y: Vec<f64> = flat_grad
                    .iter()
                    .zip(&st.prev_flat_grad)
                    .map(|(a, b)| a - b)
                    .collect();
                let s: Vec<f64> = st.d.iter().map(|d| d * st.t).collect();
                let ys = dot(&y, &s);
                if ys > 1e-10 {
                    if st.old_dirs.len() == c.history_size {
                        st.old_dirs.pop_front();
                        st.old_stps.pop_front();
                        st.ro.pop_front();
                    }
                    st.h_diag = ys / dot(&y, &y);
                    st.old_dirs.push_back(y);
                    st.old_stps.push_back(s);
                    st.ro.push_back(1.0 / ys);
                }
                let num_old = st.old_dirs.len();
                let mut al = vec![0.0; num_old];
                let mut q: Vec<f64> = flat_grad.iter().map(|g| -g).collect();
                for i in (0..num_old).rev() {
                    al[i] = dot(&st.old_stps[i], &q) * st.ro[i];
                    q.iter_mut()
                        .zip(&st.old_dirs[i])
                        .for_each(|(q, y)| *q += -al[i] * y);
                }
                let mut r: Vec<f64> = q.iter().map(|q| q * st.h_diag).collect();
                for (((y, s), ro), al) in st.old_dirs.iter().zip(&st.old_stps).zip(&st.ro).zip(&al)
                {
                    let be_i = dot(y, &r) * ro;
                    r.iter_mut().zip(s).for_each(|(r, s)| *r += (al - be_i) * s);
                }
                st.d = r;
            }
            st.prev_flat_grad.clone_from(&flat_grad);
            st.prev_loss = loss;
            st.t = if st.n_iter == 1 {
                (1.0 / flat_grad.iter().map(|g| g.abs()).sum::<f64>()).min(1.0) * c.lr
            } else {
                c.lr
            };
            let gtd = dot(&flat_grad, &st.d);
            if gtd > -c.tolerance_change {
                break;
            }
            let ls_func_evals;
            let opt_cond;
            match c.line_search {
                LineSearch::StrongWolfe => {
                    let at0 = Point {
                        t: 0.0,
                        f: loss,
                        g: flat_grad,
                        gtd,
                    };
                    let max_ls = max_eval.saturating_sub(current_evals);
                    let (p, evals) = strong_wolfe(
                        &mut eval,
                        &*x,
                        st.t,
                        &st.d,
                        &at0,
                        c.tolerance_change,
                        max_ls,
                    )?;
                    (loss, flat_grad, st.t, ls_func_evals) = (p.f, p.g, p.t, evals);
                    x.iter_mut().zip(&st.d).for_each(|(x, d)| *x += st.t * d);
                    opt_cond = max_abs(&flat_grad) <= c.tolerance_grad;
                }
                LineSearch::None => {
                    x.iter_mut().zip(&st.d).for_each(|(x, d)| *x += st.t * d);
                    if n_iter == c.max_iter {
                        ls_func_evals = 0;
                        opt_cond = false;
                    } else {
                        (loss, flat_grad) = eval(x)?;
                        opt_cond = max_abs(&flat_grad) <= c.tolerance_grad;
                        ls_func_evals = 1;
                    }
                }
            }
            current_evals += ls_func_evals;
            st.func_evals += ls_func_evals;
            if n_iter == c.max_iter
                || current_evals >= max_eval
                || opt_cond
                || max_abs(&st.d) * st.t.abs() <= c.tolerance_change
                || (loss - st.prev_loss).abs() < c.tolerance_change
            {
                break;
            }
        }
        Ok(orig_loss)
    }

    /// The state as named arrays: the scalars `func_evals`, `n_iter`, `t`, `H_diag`,
    /// `prev_loss`, the vectors `d`, `prev_flat_grad`, `ro` and the matrices (pairs × n)
    /// `old_dirs`, `old_stps` (PyTorch's names).
    #[must_use]
    pub fn state(&self) -> StateTensors {
        let s = &self.state;
        let rows = |v: &VecDeque<Vec<f64>>| {
            ArrayD::from_shape_vec(
                IxDyn(&[v.len(), self.n]),
                v.iter().flatten().copied().collect(),
            )
            .unwrap_or_else(|e| unreachable!("rows of n: {e}"))
        };
        vec![
            ("func_evals".into(), arr0(s.func_evals as f64).into_dyn()),
            ("n_iter".into(), arr0(s.n_iter as f64).into_dyn()),
            ("t".into(), arr0(s.t).into_dyn()),
            ("H_diag".into(), arr0(s.h_diag).into_dyn()),
            ("prev_loss".into(), arr0(s.prev_loss).into_dyn()),
            ("d".into(), flat(&s.d)),
            ("prev_flat_grad".into(), flat(&s.prev_flat_grad)),
            ("ro".into(), flat(&s.ro.iter().copied().collect::<Vec<_>>())),
            ("old_dirs".into(), rows(&s.old_dirs)),
            ("old_stps".into(), rows(&s.old_stps)),
        ]
    }

    /// Restores a state written by [`Lbfgs::state`].
    ///
    /// # Errors
    /// [`NnError::InvalidParameter`] or [`NnError::Shape`] for a missing or ill-shaped entry.
    pub fn set_state(&mut self, state: &StateTensors) -> Result<()> {
        let n = self.n;
        let count = |name: &str| -> Result<usize> {
            let v = take_scalar(state, "L-BFGS", name)?;
            if v >= 0.0 && v.fract() == 0.0 && v < 2f64.powi(53) {
                Ok(v as usize)
            } else {
                Err(NnError::invalid(
                    format!("L-BFGS state {name}"),
                    format!("{v}: not a count"),
                ))
            }
        };
        let n_iter = count("n_iter")?;
        let started = n_iter > 0;
        let len = if started { n } else { 0 };
        let old_dirs = take_rows(state, "L-BFGS", "old_dirs", n)?;
        let old_stps = take_rows(state, "L-BFGS", "old_stps", n)?;
        let ro = take_vector(state, "L-BFGS", "ro", old_dirs.len())?;
        if old_stps.len() != old_dirs.len() || old_dirs.len() > self.config.history_size {
            return Err(NnError::invalid(
                "L-BFGS state",
                format!(
                    "{} old_dirs and {} old_stps: must be equal and at most history_size {}",
                    old_dirs.len(),
                    old_stps.len(),
                    self.config.history_size
                ),
            ));
        }
        self.state = State {
            func_evals: count("func_evals")?,
            n_iter,
            d: take_vector(state, "L-BFGS", "d", len)?,
            t: take_scalar(state, "L-BFGS", "t")?,
            old_dirs: old_dirs.into(),
            old_stps: old_stps.into(),
            ro: ro.into(),
            h_diag: take_scalar(state, "L-BFGS", "H_diag")?,
            prev_flat_grad: take_vector(state, "L-BFGS", "prev_flat_grad", len)?,
            prev_loss: take_scalar(state, "L-BFGS", "prev_loss")?,
        };
        Ok(())
    }
}
