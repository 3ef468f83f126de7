//! Super-resolution meets evolution: a coarse state prolonged onto a grid twice as fine by
//! interpolation (the baseline), by a trained super-resolution model, or by the model and a
//! constraint projection, to be evolved there and compared with a run that was fine all
//! along.
//!
//! The interpolation is [`Interp`] without `align_corners` (PyInterpX's least-squares or
//! Lagrange stencils; a model's own): with the coarse boxes' 3 ghost cells filled, output
//! point `m` of a box whose first valid cell is `lo` is the centre of fine cell
//! `2·lo − 1 + m`, so points `1 ..= 2·box` are the fine box's valid cells.

use gr_core::evolve::{Evolution, Setup, UniformGrid};
use gr_core::interp::Interp;
use gr_core::{Boxes, GrError};
use gr_nn::Params;
use ndarray::s;

use crate::sr::eval::{project, projection_start};
use crate::sr::model::SrModel;
use crate::sr::physics::Physics;
use crate::sr::Result;

/// A trained super-resolution model.
#[derive(Clone, Copy)]
pub struct Trained<'a> {
    /// The model.
    pub model: &'a SrModel,
    /// Its trained parameters.
    pub params: &'a Params,
    /// The boxes' physics it was trained with (its variables and its loss).
    pub physics: &'a Physics,
}

/// How a coarse state is brought onto the grid twice as fine.
#[derive(Clone, Copy)]
pub enum Refinement<'a> {
    /// Interpolation alone (the baseline).
    Interpolation(&'a Interp),
    /// A trained model: its interpolation and its correction.
    Model(Trained<'a>),
    /// The model, then this many L-BFGS iterations of test-time constraint projection of
    /// each box ([`project`] on the model's loss, starting from the interpolation where the
    /// model's loss is the larger).
    Projected(Trained<'a>, usize),
}

impl Refinement<'_> {
    /// The name of a table row.
    #[must_use]
    pub fn name(&self) -> &'static str {
        match self {
            Refinement::Interpolation(_) => "interpolation",
            Refinement::Model(_) => "model",
            Refinement::Projected(..) => "model + projection",
        }
    }

    fn interp(&self) -> Option<&Interp> {
        match self {
            Refinement::Interpolation(i) => Some(i),
            Refinement::Model(t) | Refinement::Projected(t, _) => t.model.interp(),
        }
    }

    /// The fine boxes of the coarse boxes `coarse` (with ghosts; output spacing `dx`), with
    /// the variables of `coarse`.
    fn apply(&self, coarse: &Boxes, dx: f64) -> Result<Boxes> {
        let (t, iterations) = match *self {
            Refinement::Interpolation(i) => return Ok(i.apply(coarse)?),
            Refinement::Model(t) => (t, 0),
            Refinement::Projected(t, k) => (t, k),
        };
        let inputs = coarse.select_vars(&t.physics.vars(), "the super-resolution model")?;
        let (y, x) = t.model.apply(t.params, &inputs)?;
        let y = if iterations == 0 {
            y
        } else {
            let loss = |b: &Boxes| t.physics.report(b, dx).map(|r| r.total.loss);
            let l_x = loss(&x)?;
            let (start, _) = projection_start(&y, &x, loss(&y)?, l_x);
            project(start, dx, t.physics, l_x, iterations)?
        };
        let names: Vec<&str> = coarse.vars.iter().map(String::as_str).collect();
        Ok(y.select_vars(&names, "the refined evolution")?)
    }
}

/// The grid twice as fine as `grid` over the same domain, boxes of twice the edge.
///
/// # Errors
/// As [`UniformGrid::new`].
pub fn finer_grid(grid: &UniformGrid) -> gr_core::Result<UniformGrid> {
    UniformGrid::new(
        grid.cells.map(|c| 2 * c),
        grid.dx / 2.0,
        grid.prob_lo,
        2 * grid.box_cells,
    )
}

/// The state of `coarse` brought by `how` (factor 2, cell centres) onto the grid of `fine`
/// (which must be [`finer_grid`] of the coarse one), as an evolution with `fine`'s setup at
/// the coarse state's time and step.
///
/// # Errors
/// [`GrError::InvalidParameter`] if the interpolation is not by 2 between cell centres or the
/// grids do not match; those of the interpolation, the model, the projection and
/// [`Evolution::new`].
pub fn refined(coarse: &Evolution, fine: Setup, how: &Refinement) -> Result<Evolution> {
    let cg = coarse.setup().grid;
    let by_two = how
        .interp()
        .is_some_and(|i| i.factor() == 2 && !i.align_corners());
    if !by_two || fine.grid != finer_grid(&cg)? {
        return Err(GrError::InvalidParameter {
            name: "refinement of an evolution".into(),
            why: "needs an interpolation by 2 between cell centres (no align_corners) onto the grid twice as fine".into(),
        }
        .into());
    }
    let out = how.apply(&coarse.state_with_ghosts()?, fine.grid.dx)?;
    let g = fine.rhs.kernel().info().ghost();
    let m = fine.grid.box_cells;
    let mut boxes = Boxes::new(
        ndarray::Array5::zeros((
            fine.grid.n_boxes(),
            out.vars.len(),
            m + 2 * g,
            m + 2 * g,
            m + 2 * g,
        )),
        out.vars.clone(),
    )?;
    boxes
        .data
        .slice_mut(s![.., .., g..g + m, g..g + m, g..g + m])
        .assign(&out.data.slice(s![.., .., 1..=m, 1..=m, 1..=m]));
    Ok(Evolution::new(fine, boxes, coarse.time(), coarse.steps())?)
}
