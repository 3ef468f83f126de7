//! The classical 4th-order Runge–Kutta step as GRTeclyn takes it (AMReX's `RungeKutta::RK4`
//! driven by `GRAMRLevel::advance` and `BinaryBHLevel`), on the boxes of a [`UniformGrid`].
//!
//! One step of size `dt` from the state `u⁰` (GRTeclyn's order of operations):
//!
//! 1. for each stage `s = 1..4` with the stage state `uˢ` (`u¹ = u⁰`): apply the [`Fixes`]
//!    to `uˢ` (at stage 1 to `u⁰` itself, which the later stages then start from), fill the
//!    ghosts ([`GhostFill`]), evaluate the right-hand side `kˢ` on the valid cells, replace it
//!    by the Sommerfeld condition next to Sommerfeld faces ([`Sommerfeld`]), and form the next
//!    stage state `u⁰ + cˢ dt kˢ` (`c = ½, ½, 1`) or, after stage 4, the new state
//!    `u⁰ + dt/6 (k¹ + 2k² + 2k³ + k⁴)`; each followed by the tensor fixes (trace-free `A_ij`);
//! 2. the fixes (trace removal and floors) on the new state.
//!
//! On several ranks, the right-hand side of the boxes whose ghost cells all come from the
//! rank's own boxes is evaluated while the other ghost cells are exchanged
//! ([`GhostFill::fill_overlapped`]); each box's values are the same either way.
//!
//! GRTeclyn applies the stage fixes to the ghost cells too, after filling them; here they are
//! applied to the valid cells before the fill, which gives the same ghosts (the fill copies or
//! mirrors values, and the fixes commute with both). Memory: the state with its ghosts, a copy
//! of its valid cells (`u⁰`), the right-hand side and one accumulator of the `kˢ`: four arrays
//! of the state's size, where AMReX keeps six.

use std::ops::Range;

use ndarray::{s, Array5, Axis, Zip};
use rayon::prelude::*;

use super::boundary::{Boundaries, GhostFill, Sommerfeld};
use super::fixes::{FixVars, Fixes};
use super::uniform_grid::UniformGrid;
use crate::boxes::{Boxes, CCZ4_VARS};
use crate::device::Device;
use crate::error::{GrError, Result};
use crate::handle::Call;
use crate::initial_data::{sample_boxes, BoxLayout, Excision, InitialData};
use crate::parallel::{local_boxes, Comm};

/// Everything that defines an evolution but its state.
#[derive(Clone, Debug)]
pub struct Setup {
    /// The grid and its boxes.
    pub grid: UniformGrid,
    /// The conditions at the faces of the domain.
    pub boundaries: Boundaries,
    /// The algebraic fixes between stages and steps.
    pub fixes: Fixes,
    /// The right-hand-side kernel with its parameters: its inputs are the state's variables,
    /// its outputs their time derivatives, named like the variables they evolve (inputs that
    /// are no output stay constant).
    pub rhs: Call,
    /// `dt = dt_multiplier · dx` (GRTeclyn's `dt_multiplier`).
    pub dt_multiplier: f64,
}

/// A state on a [`UniformGrid`] that evolves by RK4 steps (module documentation).
#[derive(Clone, Debug)]
pub struct Evolution {
    pub(super) setup: Setup,
    pub(super) ghost: usize,
    pub(super) fill: GhostFill,
    pub(super) sommerfeld: Sommerfeld,
    pub(super) fix_vars: FixVars,
    /// The state variable each output of the kernel evolves.
    pub(super) evolved: Vec<usize>,
    pub(super) state: Boxes,
    pub(super) time: f64,
    pub(super) step: u64,
    /// The grid's boxes the state holds (all of them on one rank).
    pub(super) boxes: Range<usize>,
}

impl Evolution {
    /// An evolution from `state`: the grid's boxes with the kernel's ghost width (ghost
    /// values are ignored) holding at least the kernel's inputs, at time `time` after `step`
    /// steps.
    ///
    /// # Errors
    /// [`GrError::InvalidParameter`] for a bad `dt_multiplier`, boundaries or kernel (an output
    /// that is not an input); [`GrError::Shape`] if `state` is not shaped as the grid's boxes;
    /// [`GrError::MissingField`] for an input the state lacks; [`GrError::NonFinite`] for a
    /// non-finite valid value.
    pub fn new(setup: Setup, state: Boxes, time: f64, step: u64) -> Result<Self> {
        Evolution::new_on(setup, state, time, step, &Comm::single())
    }

    /// [`Evolution::new`] of the boxes rank `comm.rank()` evolves: its [`Comm::shard`] of
    /// the grid's boxes, which `state` holds (in order), their ghost cells coming from the
    /// other ranks' boxes through [`GhostFill::distributed`]. Every rank calls it and then
    /// takes the same steps (they are collective); the states are bit for bit those boxes of
    /// the same evolution on one rank.
    ///
    /// # Errors
    /// As [`Evolution::new`]; [`GrError::Parallel`] if the grid has fewer boxes than there
    /// are ranks.
    pub fn new_on(setup: Setup, state: Boxes, time: f64, step: u64, comm: &Comm) -> Result<Self> {
        if !(setup.dt_multiplier.is_finite() && setup.dt_multiplier > 0.0) {
            return Err(GrError::InvalidParameter {
                name: "dt_multiplier".into(),
                why: format!("{} must be finite and > 0", setup.dt_multiplier),
            });
        }
        let info = setup.rhs.kernel().info();
        let ghost = info.ghost();
        let grid = setup.grid;
        let n = grid.box_cells + 2 * ghost;
        let nb = grid.n_boxes();
        enough_boxes(nb, comm)?;
        let boxes = comm.shard(nb);
        if state.n_boxes() != boxes.len() || state.n() != n {
            return Err(GrError::Shape {
                what: "initial state of the evolution".into(),
                expected: format!(
                    "{} boxes of {n}^3 points ({}^3 cells and {ghost} ghosts each side)",
                    boxes.len(),
                    grid.box_cells
                ),
                got: format!("{} boxes of {}^3 points", state.n_boxes(), state.n()),
            });
        }
        // In standard layout, which the fixes and the boundary conditions walk as slices.
        let state = state.select_vars(info.inputs, info.name)?;
        let evolved =
            info.outputs
                .iter()
                .map(|o| {
                    info.inputs.iter().position(|i| i == o).ok_or_else(|| {
                        GrError::InvalidParameter {
                            name: format!("right-hand-side kernel {}", info.name),
                            why: format!(
                                "its output '{o}' is not one of its inputs (the evolved variables)"
                            ),
                        }
                    })
                })
                .collect::<Result<_>>()?;
        let fill = if comm.is_parallel() {
            GhostFill::distributed(&grid, &setup.boundaries, ghost, comm)?
        } else {
            GhostFill::new(&grid, &setup.boundaries, ghost)?
        };
        let sommerfeld = Sommerfeld::new(&grid, &setup.boundaries, ghost, ghost, boxes.clone());
        let fix_vars = FixVars::find(&state)?;
        let setup = Setup {
            rhs: setup.rhs.clone().unchecked(),
            ..setup
        };
        let evolution = Evolution {
            setup,
            ghost,
            fill,
            sommerfeld,
            fix_vars,
            evolved,
            state,
            time,
            step,
            boxes,
        };
        evolution.check_finite()?;
        Ok(evolution)
    }

    /// The part of this evolution (of every box of the grid) that rank `comm.rank()` evolves
    /// ([`Evolution::new_on`] of its boxes). With one rank it is `self`.
    ///
    /// # Errors
    /// [`GrError::Parallel`] if the evolution is already split, or the grid has fewer boxes
    /// than there are ranks.
    pub fn distribute(self, comm: &Comm) -> Result<Self> {
        if !comm.is_parallel() {
            return Ok(self);
        }
        if self.is_distributed() {
            return Err(GrError::Parallel {
                problem: "this evolution is already split over ranks".into(),
                fix: "distribute an evolution of every box of the grid".into(),
            });
        }
        let nb = self.setup.grid.n_boxes();
        enough_boxes(nb, comm)?;
        let state = local_boxes(comm, &self.state).into_owned();
        Evolution::new_on(self.setup, state, self.time, self.step, comm)
    }

    /// The grid's boxes [`Evolution::state`] holds: all of them, or a rank's part
    /// ([`Evolution::distribute`]).
    #[must_use]
    pub fn boxes(&self) -> Range<usize> {
        self.boxes.clone()
    }

    /// Whether the boxes are split over several ranks.
    #[must_use]
    pub fn is_distributed(&self) -> bool {
        self.fill.is_distributed()
    }

    /// How many of the boxes held have a ghost cell from another rank: the others' right-hand
    /// side is computed while the ghost exchange is in flight ([`GhostFill::fill_overlapped`]).
    #[must_use]
    pub fn boxes_with_halo(&self) -> usize {
        self.fill.boxes_with_halo().len()
    }

    /// An evolution from initial data at `t = 0`, evaluated at every cell centre (ghosts
    /// included, as GRTeclyn does; the evolution refills them). The kernel's inputs must be
    /// the 25 CCZ4 variables.
    ///
    /// # Errors
    /// Those of [`sample_boxes`] and [`Evolution::new`].
    pub fn from_initial_data<I: InitialData + ?Sized>(setup: Setup, data: &I) -> Result<Self> {
        Evolution::from_initial_data_on(setup, data, &Comm::single())
    }

    /// [`Evolution::from_initial_data`] on the ranks of `comm`: each rank evaluates the data
    /// on its own boxes only ([`Evolution::new_on`]), the same values as one rank.
    ///
    /// # Errors
    /// As [`Evolution::from_initial_data`] and [`Evolution::new_on`].
    pub fn from_initial_data_on<I: InitialData + ?Sized>(
        setup: Setup,
        data: &I,
        comm: &Comm,
    ) -> Result<Self> {
        let layout = setup.grid.layout(setup.rhs.kernel().info().ghost())?;
        enough_boxes(layout.n_boxes(), comm)?;
        let state = if comm.is_parallel() {
            // Box by box at the tiled layout's origins: the points of `sample_boxes` on the
            // whole layout.
            let parts = comm
                .shard(layout.n_boxes())
                .filter_map(|b| layout.box_origin(b))
                .map(|o| {
                    let one = BoxLayout::single(o, layout.dx, layout.n);
                    sample_boxes(data, &one, &Excision::none()).map(|s| s.boxes)
                })
                .collect::<Result<Vec<Boxes>>>()?;
            let views: Vec<_> = parts.iter().map(|b| b.data.view()).collect();
            let data = ndarray::concatenate(Axis(0), &views).map_err(|e| GrError::Shape {
                what: "initial data of the rank's boxes".into(),
                expected: "boxes of one size".into(),
                got: e.to_string(),
            })?;
            Boxes::new(data, CCZ4_VARS.iter().map(|v| v.to_string()).collect())?
        } else {
            sample_boxes(data, &layout, &Excision::none())?.boxes
        };
        Evolution::new_on(setup, state, 0.0, 0, comm)
    }

    /// The setup.
    #[must_use]
    pub fn setup(&self) -> &Setup {
        &self.setup
    }

    /// The state: the grid's boxes ([`Evolution::boxes`]) with [`Evolution::ghost`] ghost
    /// cells, the kernel's inputs in its order. Ghost values are those of the last stage.
    #[must_use]
    pub fn state(&self) -> &Boxes {
        &self.state
    }

    /// Ghost cells on each face of a box.
    #[must_use]
    pub fn ghost(&self) -> usize {
        self.ghost
    }

    /// The time of the state.
    #[must_use]
    pub fn time(&self) -> f64 {
        self.time
    }

    /// Steps taken since `t = 0` (as a restart records them).
    #[must_use]
    pub fn steps(&self) -> u64 {
        self.step
    }

    /// The time step, `dt_multiplier · dx`.
    #[must_use]
    pub fn dt(&self) -> f64 {
        self.setup.dt_multiplier * self.setup.grid.dx
    }

    /// The state's valid cells as a one-level hierarchy (one patch per box held).
    ///
    /// # Errors
    /// None in practice (the state is always shaped as the grid).
    pub fn to_hierarchy(&self) -> Result<crate::amr::Hierarchy> {
        self.setup.grid.to_hierarchy(
            &self.state,
            self.boxes.start,
            self.ghost,
            self.time,
            self.step,
        )
    }

    /// The state with its ghost cells filled from the valid cells (for diagnostics that take
    /// derivatives, e.g. the constraints). Collective on several ranks.
    ///
    /// # Errors
    /// None in practice.
    pub fn state_with_ghosts(&self) -> Result<Boxes> {
        let mut s = self.state.clone();
        self.fill.fill(&mut s)?;
        Ok(s)
    }

    /// Reverse mode of [`Evolution::state_with_ghosts`]: adds the cotangent of each ghost
    /// cell of `bar` to the valid cell it is filled from (with its parity sign) and sets the
    /// ghost entries to 0, so that a function of the state with ghosts (e.g. of its
    /// constraints) becomes one of the valid cells, as [`Evolution::gradient`] takes them.
    ///
    /// # Errors
    /// [`GrError::Shape`] if `bar` is not shaped as the state.
    pub fn state_with_ghosts_adjoint(&self, bar: &mut Boxes) -> Result<()> {
        self.fill.fill_adjoint(bar)
    }

    /// One RK4 step of size [`Evolution::dt`] (module documentation). Collective on several
    /// ranks.
    ///
    /// # Errors
    /// [`GrError::NonFinite`] naming the step, time, box, cell and variable of the first
    /// non-finite value of the new state (the state is then the one before the step, with the
    /// fixes applied); errors of the kernel (the state is then undefined).
    pub fn step(&mut self) -> Result<()> {
        self.advance(None)
    }

    /// [`Evolution::step`], returning what its adjoint needs.
    pub(super) fn recorded_step(&mut self) -> Result<StepRecord> {
        let mut rec = StepRecord {
            start: self.state.clone(),
            filled: Vec::with_capacity(4),
            updated: Vec::with_capacity(4),
        };
        self.advance(Some(&mut rec))?;
        Ok(rec)
    }

    /// [`Evolution::step`], adding to `record` (if given) the stage states the adjoint needs.
    pub(super) fn advance(&mut self, mut record: Option<&mut StepRecord>) -> Result<()> {
        let dt = self.dt();
        let g = self.ghost;
        let m = self.setup.grid.box_cells;
        let valid = g..g + m;
        let fixes = self.setup.fixes;
        let stage = &mut self.state;
        fixes.apply(stage, &self.fix_vars, g);
        let old: Array5<f64> = stage
            .data
            .slice(s![.., .., valid.clone(), valid.clone(), valid.clone()])
            .to_owned();
        // The right-hand side of a stage, axes (box, output, x, y, z) over the valid cells,
        // and the sum of the stages' right-hand sides.
        let mut k = Array5::zeros((stage.n_boxes(), self.evolved.len(), m, m, m));
        let mut acc = k.clone();
        let (rhs, dx) = (&self.setup.rhs, self.setup.grid.dx);
        for s_idx in 0..4 {
            if s_idx > 0 {
                fixes.apply(stage, &self.fix_vars, g);
            }
            // The right-hand side of the stage state, its ghosts filled, with the Sommerfeld
            // condition. On the CPU, that of the boxes with no ghost cell from another rank
            // is computed while those of the others are in flight, a box per thread at a
            // time, letting MPI progress in between (on one rank, in one pass).
            if rhs.on() == Device::Cpu {
                let early = self.fill.boxes_without_halo();
                let part_len = if self.fill.is_distributed() {
                    rayon::current_num_threads()
                } else {
                    early.len().max(1)
                };
                self.fill.fill_overlapped(stage, |stage, progress| {
                    for part in early.chunks(part_len) {
                        rhs.forward_into(stage, part, dx, k.view_mut())?;
                        progress();
                    }
                    Ok::<(), GrError>(())
                })??;
                let late = self.fill.boxes_with_halo();
                if !late.is_empty() {
                    rhs.forward_into(stage, late, dx, k.view_mut())?;
                }
            } else {
                self.fill.fill(stage)?;
                k = rhs.forward(stage, dx)?;
            }
            if let Some(r) = record.as_deref_mut() {
                r.filled.push(stage.clone());
            }
            self.sommerfeld.apply(stage, &self.evolved, k.view_mut())?;
            let (c, w) = [(0.5, 1.0), (0.5, 2.0), (1.0, 2.0), (1.0 / 6.0, 1.0)][s_idx];
            let last = s_idx == 3;
            stage
                .data
                .axis_iter_mut(Axis(0))
                .into_par_iter()
                .zip(old.axis_iter(Axis(0)).into_par_iter())
                .zip(k.axis_iter(Axis(0)).into_par_iter())
                .zip(acc.axis_iter_mut(Axis(0)).into_par_iter())
                .for_each(|(((mut u, u0), kb), mut ab)| {
                    for (o, &v) in self.evolved.iter().enumerate() {
                        let uv = u.slice_mut(s![v, valid.clone(), valid.clone(), valid.clone()]);
                        let zip = Zip::from(uv)
                            .and(u0.index_axis(Axis(0), v))
                            .and(kb.index_axis(Axis(0), o))
                            .and(ab.index_axis_mut(Axis(0), o));
                        if last {
                            zip.for_each(|u, &u0, &k, a| *u = u0 + c * dt * (*a + k));
                        } else {
                            zip.for_each(|u, &u0, &k, a| {
                                *a = if s_idx == 0 { k } else { *a + w * k };
                                *u = u0 + c * dt * k;
                            });
                        }
                    }
                });
            if let Some(r) = record.as_deref_mut() {
                r.updated.push(stage.clone());
            }
            fixes.tensors_only().apply(stage, &self.fix_vars, g);
        }
        fixes.apply(stage, &self.fix_vars, g);
        let (time, step) = (self.time + dt, self.step + 1);
        if let Err(e) = check_finite(stage, &self.setup.grid, self.boxes.start, g, step, time) {
            stage
                .data
                .slice_mut(s![.., .., valid.clone(), valid.clone(), valid])
                .assign(&old);
            return Err(e);
        }
        self.time = time;
        self.step = step;
        Ok(())
    }

    fn check_finite(&self) -> Result<()> {
        check_finite(
            &self.state,
            &self.setup.grid,
            self.boxes.start,
            self.ghost,
            self.step,
            self.time,
        )
    }
}

/// The states inside one step that its adjoint needs (`Evolution::advance`): the state it
/// starts from (before the fixes), each stage state with its ghosts filled (after the fixes),
/// and each RK update before its tensor fixes.
#[derive(Clone, Debug)]
pub(super) struct StepRecord {
    pub(super) start: Boxes,
    pub(super) filled: Vec<Boxes>,
    pub(super) updated: Vec<Boxes>,
}

/// Checks that each rank of `comm` gets at least one of `nb` boxes.
fn enough_boxes(nb: usize, comm: &Comm) -> Result<()> {
    if nb < comm.size() {
        return Err(GrError::Parallel {
            problem: format!(
                "the grid has {nb} boxes, fewer than the {} ranks",
                comm.size()
            ),
            fix: "use smaller boxes (max_grid_size) or fewer ranks".into(),
        });
    }
    Ok(())
}

/// The first non-finite valid value of `state` (the grid's boxes from `first`), as an error
/// naming where it is.
fn check_finite(
    state: &Boxes,
    grid: &UniformGrid,
    first: usize,
    g: usize,
    step: u64,
    time: f64,
) -> Result<()> {
    let m = grid.box_cells;
    let bad = state
        .data
        .axis_iter(Axis(0))
        .into_par_iter()
        .enumerate()
        .find_map_first(|(b, u)| {
            // A sum is finite only if every term is: one fast pass, then the search.
            let valid = u.slice(s![.., g..g + m, g..g + m, g..g + m]);
            if valid.iter().map(|x| x * 0.0).sum::<f64>() == 0.0 {
                return None;
            }
            for (v, uv) in valid.axis_iter(Axis(0)).enumerate() {
                for ((i, j, k), &x) in uv.indexed_iter() {
                    if !x.is_finite() {
                        return Some((b, v, [i, j, k], x));
                    }
                }
            }
            None
        });
    let Some((b, v, l, value)) = bad else {
        return Ok(());
    };
    let b = first + b;
    let lo = grid.box_lo(b);
    let c: [i64; 3] = std::array::from_fn(|d| (lo[d] + l[d]) as i64);
    let x = grid.position(c);
    Err(GrError::NonFinite {
        origin: format!(
            "evolution at step {step}, t = {time}, cell ({}, {}, {}) of the level at (x, y, z) = ({}, {}, {})",
            c[0], c[1], c[2], x[0], x[1], x[2]
        ),
        var: state.vars[v].clone(),
        boxi: b,
        x: l[0],
        y: l[1],
        z: l[2],
        value,
    })
}
