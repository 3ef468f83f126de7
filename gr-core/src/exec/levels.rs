//! A kernel on levels of mesh refinement: [`Call::forward_levels`] cuts each level into
//! boxes ([`crate::tiles::cut`]), validates them where the call is checked, runs the kernel,
//! and puts its outputs back on the level's patches, NaN at the cells whose stencil reaches
//! beyond the level's data. On several ranks ([`Call::forward_levels_on`]) the boxes are
//! split over them.

use std::time::{Duration, Instant};

use crate::amr::{Hierarchy, Level};
use crate::boxes::var_indices;
use crate::error::{GrError, Result};
use crate::handle::Call;
use crate::parallel::{gather_boxes, local_boxes, Comm};
use crate::tiles::{self, Fill, LevelBoxes};

/// How [`Call::forward_levels`] cuts the levels into boxes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LevelOptions {
    /// Interior points per box edge (the boxes add the kernel's ghost points).
    pub box_interior: usize,
    /// How points outside a level's patches are filled ([`Fill::Flat`]: the cells that read
    /// them have no value).
    pub fill: Fill,
}

impl Default for LevelOptions {
    fn default() -> Self {
        LevelOptions {
            box_interior: 16,
            fill: Fill::Flat,
        }
    }
}

/// What [`Call::forward_levels`] did on one level.
#[derive(Clone, Debug, PartialEq)]
pub struct LevelRun {
    /// The level's number in the input.
    pub level: usize,
    /// Boxes the level was cut into.
    pub boxes: usize,
    /// Cells of the level's patches.
    pub cells: usize,
    /// Cells without a value (NaN): their stencil reaches beyond the level's data.
    pub nan_cells: usize,
    /// Box points filled from the coarser level ([`Fill::Coarse`]).
    pub coarse_points: usize,
    /// Time to cut the level into boxes (and validate them).
    pub cut_time: Duration,
    /// Time of the kernel alone.
    pub kernel_time: Duration,
}

/// The outputs of [`Call::forward_levels`].
#[derive(Clone, Debug)]
pub struct LevelOutputs {
    /// The kernel's outputs (one variable per output component, e.g. `Ham`, `Mom1..3`) on
    /// the selected levels, with their patches, spacing and domain.
    pub outputs: Hierarchy,
    /// One entry per selected level.
    pub runs: Vec<LevelRun>,
}

impl Call {
    /// The kernel's outputs on the levels `levels` of `h` (increasing level numbers), at
    /// every cell of their patches: NaN where the stencil would read a point no patch of the
    /// level holds (unless [`Fill::Coarse`] filled it from the coarser level). A checked call
    /// validates the boxes first; a bad point is reported by `origin`, level, patch and cell.
    ///
    /// # Errors
    /// [`GrError::MissingField`] for an input the hierarchy lacks; the validation errors,
    /// located on the level; [`GrError::InvalidParameter`] for a level the hierarchy does not
    /// have; the kernel's own errors.
    pub fn forward_levels(
        &self,
        h: &Hierarchy,
        levels: &[usize],
        opts: LevelOptions,
        origin: &str,
    ) -> Result<LevelOutputs> {
        self.forward_levels_on(h, levels, opts, origin, &Comm::single())
    }

    /// [`Call::forward_levels`] on the ranks of `comm`, each holding the whole of `h`: each
    /// level's boxes are split over the ranks ([`Comm::shard`]), each rank runs the kernel on
    /// its own, and the outputs are gathered, so that every rank returns the outputs of one
    /// rank, bit for bit (each box's values are computed on their own). Collective.
    ///
    /// # Errors
    /// As [`Call::forward_levels`] (every rank validates every box, so all of them fail
    /// alike).
    pub fn forward_levels_on(
        &self,
        h: &Hierarchy,
        levels: &[usize],
        opts: LevelOptions,
        origin: &str,
        comm: &Comm,
    ) -> Result<LevelOutputs> {
        let info = self.kernel().info();
        let ratios = h.ratios_between(levels)?;
        var_indices(&h.vars, info.inputs, info.name)?;
        let g = info.ghost();
        let mut out_levels = Vec::with_capacity(levels.len());
        let mut runs = Vec::with_capacity(levels.len());
        for &l in levels {
            let start = Instant::now();
            let lb = tiles::cut(h, l, opts.box_interior, g, opts.fill, Some(info.inputs))?;
            self.validate(&lb.boxes)
                .map_err(|e| locate(e, &lb, &h.levels[l], l, origin))?;
            let cut_time = start.elapsed();
            let start = Instant::now();
            let mine = self
                .clone()
                .unchecked()
                .forward(&local_boxes(comm, &lb.boxes), lb.dx)?;
            let values = gather_boxes(comm, mine, "the outputs gathered from the ranks")?;
            let kernel_time = start.elapsed();
            let valid = lb.valid_interior(g);
            let patches = tiles::paste(&lb, &h.levels[l], values.view(), &valid)?;
            let cells = h.levels[l].n_points();
            let nan_cells = patches
                .iter()
                .map(|p| p.data.iter().filter(|v| v.is_nan()).count())
                .sum::<usize>()
                / info.outputs.len().max(1);
            runs.push(LevelRun {
                level: l,
                boxes: lb.tiles.len(),
                cells,
                nan_cells,
                coarse_points: lb.source_counts()[1],
                cut_time,
                kernel_time,
            });
            out_levels.push(Level {
                patches,
                ..h.levels[l].clone_geometry()
            });
        }
        Ok(LevelOutputs {
            outputs: Hierarchy {
                vars: info.outputs.iter().map(|s| (*s).to_string()).collect(),
                ref_ratios: ratios,
                levels: out_levels,
                ..h.clone_geometry()
            },
            runs,
        })
    }
}

/// A validation error of the boxes of `lb` restated at the level's patch and cell.
fn locate(mut e: GrError, lb: &LevelBoxes, level: &Level, l: usize, origin: &str) -> GrError {
    if let GrError::NonFinite {
        origin: o,
        boxi,
        x,
        y,
        z,
        ..
    }
    | GrError::BadState {
        origin: o,
        boxi,
        x,
        y,
        z,
        ..
    } = &mut e
    {
        let g = lb.ghost as i64;
        let tile = lb.tiles[*boxi];
        let p = [*x, *y, *z];
        let cell: [i64; 3] = std::array::from_fn(|d| tile.lo[d] - g + p[d] as i64);
        let patch = level
            .patches
            .iter()
            .position(|q| q.bx.contains(cell))
            .unwrap_or(lb.patch_of[*boxi]);
        *o = format!("{origin}: level {l} (box = patch of the level, point = its cell index)");
        *boxi = patch;
        [*x, *y, *z] = cell.map(|c| usize::try_from(c).unwrap_or(0));
    }
    e
}
