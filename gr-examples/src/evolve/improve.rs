//! Differentiating through an evolution, the example: adjust free fields of the initial data
//! (e.g. the conformal factor χ of the approximate Bowen–York binary) by gradient descent so
//! that the constraint violation *after* a short evolution falls.
//!
//! The loss is `L = mean(H²) + mean(M_i²)` over the valid cells of the state after `steps`
//! RK4 steps (the constraints from the state with its ghosts filled, metric Ricci tensor); its
//! gradient with respect to the initial state comes from [`Evolution::gradient`], through the
//! constraint kernel's adjoint and the ghost fill's. Each iteration moves the chosen fields
//! along the negative gradient, scaled so that the largest change is `step_size` times the
//! field's largest magnitude, halving the step until the loss falls (at most 20 halvings).

use gr_core::ccz4::{self, Ricci};
use gr_core::evolve::Evolution;
use gr_core::{Boxes, GrError, Result};
use ndarray::{s, Axis};

/// The loss after `steps` steps from the state of `e` and its gradient with respect to that
/// state (valid cells).
///
/// # Errors
/// Those of the steps, the kernels and their adjoints.
pub fn loss_after(e: &Evolution, steps: usize) -> Result<(f64, Boxes)> {
    let mut e = e.clone();
    e.gradient(steps, None, |e| {
        let state = e.state_with_ghosts()?;
        let call = ccz4::kernel(Ricci::Metric).call().unchecked();
        let dx = e.setup().grid.dx;
        let out = call.forward(&state, dx)?;
        // The constraints' interior is the valid cells plus (ghost − 2) layers.
        let (m, off) = (e.setup().grid.box_cells, e.ghost() - 2);
        let valid = s![.., .., off..off + m, off..off + m, off..off + m];
        let n = (out.shape()[0] * m * m * m) as f64;
        let (mut loss, mut out_bar) = (0.0, ndarray::Array5::zeros(out.raw_dim()));
        for (k, weight) in [1.0, 1.0, 1.0, 1.0].into_iter().enumerate() {
            let x = out.slice(valid).index_axis(Axis(1), k).to_owned();
            loss += weight * x.iter().map(|v| v * v).sum::<f64>() / n;
            out_bar
                .slice_mut(valid)
                .index_axis_mut(Axis(1), k)
                .assign(&(x * (2.0 * weight / n)));
        }
        let grad = call.adjoint(&state, dx, out_bar.view())?;
        let mut bar = Boxes::new(grad, state.vars.clone())?;
        e.state_with_ghosts_adjoint(&mut bar)?;
        Ok((loss, bar))
    })
}

/// Gradient descent on the variables `fields` of the state of `e` (module documentation):
/// returns the improved evolution (at the improved initial state) and the loss after `steps`
/// steps before and after each iteration (`iterations + 1` values).
///
/// # Errors
/// [`GrError::MissingField`] for a field the state lacks; those of [`loss_after`].
pub fn improve_initial_data(
    e: &Evolution,
    fields: &[&str],
    steps: usize,
    iterations: usize,
    step_size: f64,
) -> Result<(Evolution, Vec<f64>)> {
    let idx = fields
        .iter()
        .map(|f| {
            e.state().var_index(f).ok_or_else(|| GrError::MissingField {
                kernel: "improve_initial_data".into(),
                field: (*f).into(),
                available: e.state().vars.join(", "),
            })
        })
        .collect::<Result<Vec<_>>>()?;
    let mut current = e.clone();
    let (mut loss, mut grad) = loss_after(&current, steps)?;
    let mut history = vec![loss];
    for _ in 0..iterations {
        let mut trial_step = step_size;
        let mut accepted = None;
        for _ in 0..20 {
            let mut state = current.state().clone();
            for &v in &idx {
                let g = grad.data.index_axis(Axis(1), v);
                let gmax = g.iter().fold(0.0f64, |a, x| a.max(x.abs()));
                let umax = state
                    .data
                    .index_axis(Axis(1), v)
                    .iter()
                    .fold(0.0f64, |a, x| a.max(x.abs()));
                if gmax == 0.0 {
                    continue;
                }
                let scale = trial_step * umax / gmax;
                state
                    .data
                    .index_axis_mut(Axis(1), v)
                    .zip_mut_with(&g, |u, g| *u -= scale * g);
            }
            let trial = Evolution::new(
                current.setup().clone(),
                state,
                current.time(),
                current.steps(),
            )?;
            let (l, gr) = loss_after(&trial, steps)?;
            if l < loss {
                accepted = Some((trial, l, gr));
                break;
            }
            trial_step *= 0.5;
        }
        let Some((trial, l, g)) = accepted else {
            break;
        };
        (current, loss, grad) = (trial, l, g);
        history.push(loss);
    }
    Ok((current, history))
}
