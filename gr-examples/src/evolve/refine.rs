//! Super-resolution meets evolution, its first part: a coarse state prolonged onto a grid
//! twice as fine by interpolation (the baseline a model's correction is measured against),
//! to be evolved there and compared with a run that was fine all along.
//!
//! The interpolation is [`Interp`] without `align_corners` (PyInterpX's least-squares or
//! Lagrange stencils): with the coarse boxes' 3 ghost cells filled, output point `m` of a box
//! whose first valid cell is `lo` is the centre of fine cell `2·lo − 1 + m`, so points
//! `1 ..= 2·box` are the fine box's valid cells.

use gr_core::evolve::{Evolution, Setup, UniformGrid};
use gr_core::interp::Interp;
use gr_core::{Boxes, GrError, Result};
use ndarray::s;

/// The grid twice as fine as `grid` over the same domain, boxes of twice the edge.
///
/// # Errors
/// As [`UniformGrid::new`].
pub fn finer_grid(grid: &UniformGrid) -> Result<UniformGrid> {
    UniformGrid::new(
        grid.cells.map(|c| 2 * c),
        grid.dx / 2.0,
        grid.prob_lo,
        2 * grid.box_cells,
    )
}

/// The state of `coarse` interpolated by `interp` (factor 2, cell centres) onto the grid of
/// `fine` (which must be [`finer_grid`] of the coarse one), as an evolution with `fine`'s
/// setup at the coarse state's time and step.
///
/// # Errors
/// [`GrError::InvalidParameter`] if the interpolation is not by 2 between cell centres or the
/// grids do not match; those of the interpolation and of [`Evolution::new`].
pub fn interpolated(coarse: &Evolution, fine: Setup, interp: &Interp) -> Result<Evolution> {
    let cg = coarse.setup().grid;
    if interp.factor() != 2 || interp.align_corners() || fine.grid != finer_grid(&cg)? {
        return Err(GrError::InvalidParameter {
            name: "refinement of an evolution".into(),
            why: "needs an interpolation by 2 between cell centres (no align_corners) onto the grid twice as fine".into(),
        });
    }
    let state = coarse.state_with_ghosts()?;
    let out = interp.apply(&state)?;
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
    Evolution::new(fine, boxes, coarse.time(), coarse.steps())
}
