//! Boundary conditions as GRTeclyn implements them (`Source/GRTeclynCore/BoundaryConditions.cpp`
//! and the `BCRec`s of `GRAMRLevel::stateVariableSetUp`), and the ghost exchange between the
//! boxes of a [`UniformGrid`].
//!
//! **Ghost cells.** Before every right-hand-side evaluation each ghost cell of a box takes the
//! value of one valid cell: a ghost inside the domain that of the neighbouring box's cell; one
//! outside, on each axis where it is outside, by the condition of that face:
//!
//! * [`Boundary::Periodic`]: the cell one domain length away;
//! * [`Boundary::Reflective`]: the mirror cell (`−1 − i` at the low face), times the parity of
//!   the variable on that axis ([`parity`]: −1 for a tensor component with an odd number of
//!   indices along the axis), AMReX's `reflect_even` / `reflect_odd`;
//! * [`Boundary::Sommerfeld`] and [`Boundary::Static`]: the edge cell of the domain (AMReX's
//!   `foextrap`, as GRTeclyn sets it for both).
//!
//! A ghost outside on several axes applies the rule of each axis (they commute).
//!
//! **Sommerfeld (radiative) condition.** After the right-hand side is evaluated, in the
//! `ghost` layers of valid cells next to each Sommerfeld face (GRTeclyn's `num_ghosts`
//! layers) it is replaced, for every variable `u` with asymptotic value `u∞`, by
//!
//! `∂_t u = (u∞ − u − Σ_i x_i ∂_i u) / r`,  `x = centre of the cell − center`, `r = |x|`,
//!
//! with `∂_i u` the centred 2nd-order difference, or the one-sided 2nd-order one
//! (`∓(3u₀ − 4u₁ + u₂)/(2dx)`) at the edge cell of a face that is neither periodic nor
//! reflective. [`Boundary::Static`] is GRTeclyn's `STATIC_BC` (0): the ghosts as above and no
//! replacement (GRChombo's static condition instead sets the right-hand side to 0 there).

use std::ops::Range;

use rayon::prelude::*;

use super::halo::Halo;
use super::uniform_grid::UniformGrid;
use crate::boxes::Boxes;
use crate::error::{GrError, Result};
use crate::parallel::Comm;

/// The condition on one face of the domain (GRTeclyn's `hi_boundary` / `lo_boundary` codes in
/// [`Boundary::from_code`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Boundary {
    /// Code 0: ghosts copied from the edge cell, the interior equations up to the edge.
    Static,
    /// Code 1: the radiative condition (module documentation).
    Sommerfeld,
    /// Code 2: a symmetry plane, variables mirrored with their parity.
    Reflective,
    /// Periodic (GRTeclyn's `isPeriodic = 1` on the axis).
    Periodic,
}

impl Boundary {
    /// The condition of GRTeclyn's code (0 static, 1 Sommerfeld, 2 reflective); `None` for the
    /// codes `gr` does not implement (3 extrapolating, 4 mixed) and unknown ones.
    #[must_use]
    pub fn from_code(code: i64) -> Option<Boundary> {
        match code {
            0 => Some(Boundary::Static),
            1 => Some(Boundary::Sommerfeld),
            2 => Some(Boundary::Reflective),
            _ => None,
        }
    }

    /// Whether the stencils may read past this face (periodic or reflective), so that the
    /// Sommerfeld derivative at the edge cell is centred.
    fn is_transparent(self) -> bool {
        matches!(self, Boundary::Periodic | Boundary::Reflective)
    }
}

/// The parity of a variable under reflection of each axis, from its name: a component of
/// `h`, `A`, `Gamma`, `shift` or `B` (`h12`, `Gamma3`, ...) is odd along each axis its indices
/// name an odd number of times (GRTeclyn's `CCZ4Variables::parities`); every other variable is
/// even (scalars: `chi`, `K`, `Theta`, `lapse`, a scalar field's `phi`, `Pi`).
#[must_use]
pub fn parity(var: &str) -> [f64; 3] {
    let indices = ["h", "A", "Gamma", "shift", "B"]
        .iter()
        .find_map(|t| var.strip_prefix(t))
        .filter(|rest| {
            !rest.is_empty() && rest.len() <= 2 && rest.bytes().all(|b| (b'1'..=b'3').contains(&b))
        });
    let mut p = [1.0; 3];
    for b in indices.unwrap_or("").bytes() {
        p[usize::from(b - b'1')] *= -1.0;
    }
    p
}

/// The boundary conditions of the six faces of a grid and what the Sommerfeld condition
/// needs.
#[derive(Clone, Debug, PartialEq)]
pub struct Boundaries {
    /// The conditions of the low faces, x, y, z.
    pub lo: [Boundary; 3],
    /// The conditions of the high faces, x, y, z.
    pub hi: [Boundary; 3],
    /// The centre of the Sommerfeld condition's radius (GRTeclyn's `center`).
    pub center: [f64; 3],
    /// Variables with a non-zero asymptotic value (name, value); all others tend to 0.
    pub asymptotic: Vec<(String, f64)>,
}

impl Boundaries {
    /// Every face periodic.
    #[must_use]
    pub fn periodic() -> Self {
        Boundaries {
            lo: [Boundary::Periodic; 3],
            hi: [Boundary::Periodic; 3],
            center: [0.0; 3],
            asymptotic: Vec::new(),
        }
    }

    /// The asymptotic values of flat space that are not 0: χ, h11, h22, h33 and α tend to 1
    /// (the `nonzero_asymptotic_vars` of GRTeclyn's binary-black-hole parameter files).
    #[must_use]
    pub fn flat_space_asymptotics() -> Vec<(String, f64)> {
        ["chi", "h11", "h22", "h33", "lapse"]
            .iter()
            .map(|v| (v.to_string(), 1.0))
            .collect()
    }

    /// Checks that an axis is periodic on both faces or neither.
    ///
    /// # Errors
    /// [`GrError::InvalidParameter`] naming the axis.
    pub fn check(&self) -> Result<()> {
        if let Some(d) = (0..3)
            .find(|&d| (self.lo[d] == Boundary::Periodic) != (self.hi[d] == Boundary::Periodic))
        {
            return Err(GrError::InvalidParameter {
                name: "boundary conditions".into(),
                why: format!(
                    "axis {d} is periodic on one face only ({:?} low, {:?} high)",
                    self.lo[d], self.hi[d]
                ),
            });
        }
        if !self
            .center
            .iter()
            .chain(self.asymptotic.iter().map(|(_, v)| v))
            .all(|v| v.is_finite())
        {
            return Err(GrError::InvalidParameter {
                name: "boundary conditions".into(),
                why: "the center and the asymptotic values must be finite".into(),
            });
        }
        Ok(())
    }
}

/// One ghost cell's source: its offset in its box, the source box and offset, and the axes
/// on which the source is a mirror image (bit `d` for axis `d`).
#[derive(Clone, Copy, Debug)]
pub(super) struct GhostCopy {
    pub(super) dst: u32,
    pub(super) src_box: u32,
    pub(super) src: u32,
    pub(super) mirrored: u8,
}

/// The ghost exchange and boundary conditions of a grid's boxes: which valid cell fills each
/// ghost cell, computed once. On several ranks ([`GhostFill::distributed`]) it holds the
/// rank's boxes, and the ghost cells whose sources are on other ranks come through a
/// halo exchange with the other ranks.
#[derive(Clone, Debug)]
pub struct GhostFill {
    ghost: usize,
    n: usize,
    /// Per box held, the sources of its ghost cells that are held too (`src_box` counted
    /// from the first box held).
    per_box: Vec<Vec<GhostCopy>>,
    /// Per box, the ghost cells its valid cells fill (the same copies, by source box:
    /// `src_box` is then the box of the ghost cell), for the adjoint.
    per_source: Vec<Vec<GhostCopy>>,
    /// The ghost cells filled from other ranks' boxes.
    halo: Option<Halo>,
    /// The boxes with no ghost cell from another rank ([`GhostFill::boxes_without_halo`]).
    without_halo: Vec<usize>,
    /// The others ([`GhostFill::boxes_with_halo`]).
    with_halo: Vec<usize>,
}

/// The sources of the ghost cells of box `b` of `grid` (boxes with `ghost` ghost layers),
/// sorted by source; `src_box` is a box of the grid.
pub(super) fn ghost_sources(
    grid: &UniformGrid,
    boundaries: &Boundaries,
    ghost: usize,
    b: usize,
) -> Vec<GhostCopy> {
    let n = grid.box_cells + 2 * ghost;
    let g = ghost as i64;
    let cells = grid.cells.map(|c| c as i64);
    let offset = |p: [usize; 3]| ((p[0] * n + p[1]) * n + p[2]) as u32;
    let lo = grid.box_lo(b).map(|v| v as i64);
    let mut copies = Vec::new();
    for i in 0..n {
        for j in 0..n {
            for k in 0..n {
                let p = [i, j, k];
                if p.iter().all(|&v| v >= ghost && v < n - ghost) {
                    continue;
                }
                let mut c: [i64; 3] = std::array::from_fn(|d| lo[d] + p[d] as i64 - g);
                let mut mirrored = 0u8;
                for d in 0..3 {
                    let (face, low) = if c[d] < 0 {
                        (boundaries.lo[d], true)
                    } else if c[d] >= cells[d] {
                        (boundaries.hi[d], false)
                    } else {
                        continue;
                    };
                    c[d] = match (face, low) {
                        (Boundary::Periodic, true) => c[d] + cells[d],
                        (Boundary::Periodic, false) => c[d] - cells[d],
                        (Boundary::Reflective, true) => -1 - c[d],
                        (Boundary::Reflective, false) => 2 * cells[d] - 1 - c[d],
                        (_, true) => 0,
                        (_, false) => cells[d] - 1,
                    };
                    if face == Boundary::Reflective {
                        mirrored |= 1 << d;
                    }
                }
                let (src_box, l) = grid.locate(c.map(|v| v as usize));
                copies.push(GhostCopy {
                    dst: offset(p),
                    src_box: src_box as u32,
                    src: offset(l.map(|v| v + ghost)),
                    mirrored,
                });
            }
        }
    }
    copies.sort_by_key(|c| (c.src_box, c.src));
    copies
}

/// The boxes of `grid` (ascending) whose ghost cells, `ghost` layers of them, can have a
/// source in `boxes`: those within `⌈ghost / box_cells⌉` boxes of one of them along every
/// axis, counted around each axis (a periodic face joins its ends; a reflective or extrapolated
/// face takes its sources from the boxes at the face, which are as near). A superset of the
/// boxes that need `boxes`, found without the sources of every box of the grid.
fn boxes_near(grid: &UniformGrid, boxes: Range<usize>, ghost: usize) -> Vec<usize> {
    let n = grid.boxes_per_axis();
    let reach = ghost.div_ceil(grid.box_cells) as i64;
    let mut near = Vec::new();
    for b in boxes {
        let at = grid.box_lo(b).map(|c| (c / grid.box_cells) as i64);
        for dx in -reach..=reach {
            for dy in -reach..=reach {
                for dz in -reach..=reach {
                    let q = [dx, dy, dz];
                    let c: [usize; 3] =
                        std::array::from_fn(|d| (at[d] + q[d]).rem_euclid(n[d] as i64) as usize);
                    near.push((c[0] * n[1] + c[1]) * n[2] + c[2]);
                }
            }
        }
    }
    near.sort_unstable();
    near.dedup();
    near
}

/// Checks the boundaries and that the ghosts reach across no more than a whole axis.
fn check_ghosts(grid: &UniformGrid, boundaries: &Boundaries, ghost: usize) -> Result<()> {
    boundaries.check()?;
    if let Some(d) = (0..3).find(|&d| grid.cells[d] < ghost) {
        return Err(GrError::InvalidParameter {
            name: "uniform grid".into(),
            why: format!(
                "{} cells along axis {d} are fewer than the {ghost} ghost cells",
                grid.cells[d]
            ),
        });
    }
    Ok(())
}

impl GhostFill {
    /// The sources of every ghost cell of the boxes of `grid` with `ghost` ghost layers.
    ///
    /// # Errors
    /// [`GrError::InvalidParameter`] if the boundaries are inconsistent ([`Boundaries::check`])
    /// or a ghost reaches past a whole box of a periodic or reflective axis (more ghosts than
    /// cells along it).
    pub fn new(grid: &UniformGrid, boundaries: &Boundaries, ghost: usize) -> Result<Self> {
        check_ghosts(grid, boundaries, ghost)?;
        let per_box: Vec<Vec<GhostCopy>> = (0..grid.n_boxes())
            .into_par_iter()
            .map(|b| ghost_sources(grid, boundaries, ghost, b))
            .collect();
        let mut per_source = vec![Vec::new(); per_box.len()];
        for (b, copies) in per_box.iter().enumerate() {
            for c in copies {
                per_source[c.src_box as usize].push(GhostCopy {
                    dst: c.dst,
                    src_box: b as u32,
                    src: c.src,
                    mirrored: c.mirrored,
                });
            }
        }
        Ok(GhostFill {
            ghost,
            n: grid.box_cells + 2 * ghost,
            without_halo: (0..per_box.len()).collect(),
            with_halo: Vec::new(),
            per_box,
            per_source,
            halo: None,
        })
    }

    /// The ghost fill of the boxes rank `comm.rank()` holds, [`Comm::shard`] of the grid's
    /// boxes: sources on the rank are copied, the others come from their ranks through
    /// non-blocking messages, sent and received while the local copies are made (and what
    /// [`GhostFill::fill_overlapped`] is given runs). The values
    /// are those of [`GhostFill::new`] on one rank, bit for bit. Its [`GhostFill::fill`] is
    /// collective.
    ///
    /// # Errors
    /// As [`GhostFill::new`].
    pub fn distributed(
        grid: &UniformGrid,
        boundaries: &Boundaries,
        ghost: usize,
        comm: &Comm,
    ) -> Result<Self> {
        check_ghosts(grid, boundaries, ghost)?;
        let sources = |b: usize| ghost_sources(grid, boundaries, ghost, b);
        let mine = comm.shard(grid.n_boxes());
        let own: Vec<Vec<GhostCopy>> = mine.clone().into_par_iter().map(sources).collect();
        let others: Vec<(usize, Vec<GhostCopy>)> = boxes_near(grid, mine.clone(), ghost)
            .into_par_iter()
            .filter(|b| !mine.contains(b))
            .map(|b| (b, sources(b)))
            .collect();
        let (per_box, halo) = Halo::split(&own, &others, grid.n_boxes(), comm);
        let with_halo = halo.receiving_boxes();
        let without_halo = (0..per_box.len())
            .filter(|b| with_halo.binary_search(b).is_err())
            .collect();
        Ok(GhostFill {
            ghost,
            n: grid.box_cells + 2 * ghost,
            per_source: Vec::new(),
            per_box,
            halo: Some(halo),
            without_halo,
            with_halo,
        })
    }

    /// Ghost layers per face.
    #[must_use]
    pub fn ghost(&self) -> usize {
        self.ghost
    }

    /// The values of `boxes` as one slice after checking their shape (`what` names them in
    /// the error), the parity signs of their variables, and the lengths of a box and of one
    /// variable of a box.
    fn layout<'a>(&self, boxes: &'a mut Boxes, what: &str) -> Result<Layout<'a>> {
        let (nb, nv, n) = (boxes.n_boxes(), boxes.vars.len(), boxes.n());
        if nb != self.per_box.len() || n != self.n {
            return Err(GrError::Shape {
                what: what.into(),
                expected: format!("{} boxes of {}^3 points", self.per_box.len(), self.n),
                got: format!("{nb} boxes of {n}^3 points"),
            });
        }
        let signs = parity_signs(&boxes.vars);
        let data = boxes
            .data
            .as_slice_mut()
            .ok_or_else(|| not_contiguous(what))?;
        Ok(Layout {
            data,
            signs,
            box_len: nv * n * n * n,
            var_len: n * n * n,
        })
    }

    /// Whether the boxes are split over several ranks ([`GhostFill::distributed`]).
    #[must_use]
    pub fn is_distributed(&self) -> bool {
        self.halo.is_some()
    }

    /// Fills every ghost cell of `boxes` from the valid cells (in parallel over boxes);
    /// collective for a [`GhostFill::distributed`] fill.
    ///
    /// # Errors
    /// [`GrError::Shape`] if `boxes` is not shaped as the grid's boxes (those of the rank).
    pub fn fill(&self, boxes: &mut Boxes) -> Result<()> {
        self.fill_overlapped(boxes, |_, _| ())
    }

    /// [`GhostFill::fill`] that runs `interior` on the boxes while the ghost cells from other
    /// ranks are in flight: when it runs, the boxes of [`GhostFill::boxes_without_halo`] have
    /// every ghost cell filled, the others those from the rank's own boxes. `interior` is
    /// given a function to call between pieces of its work (on its own thread) so that the
    /// messages move meanwhile ([`Comm::exchange`]). Returns what `interior` returns. On one
    /// rank it runs after the fill.
    ///
    /// # Errors
    /// As [`GhostFill::fill`].
    pub fn fill_overlapped<R>(
        &self,
        boxes: &mut Boxes,
        interior: impl FnOnce(&Boxes, &dyn Fn()) -> R,
    ) -> Result<R> {
        let what = "boxes to fill the ghosts of";
        let Some(halo) = &self.halo else {
            self.fill_held(boxes, what)?;
            return Ok(interior(boxes, &|| ()));
        };
        let (sends, mut recvs) = halo.messages(&self.layout(boxes, what)?);
        let r = halo.comm().exchange(&sends, &mut recvs, |progress| {
            self.fill_held(boxes, what)
                .map(|()| interior(boxes, progress))
        })?;
        halo.unpack(&recvs, self.layout(boxes, what)?);
        Ok(r)
    }

    /// The boxes held (counted from the first) whose ghost cells all have their sources on
    /// this rank, ascending: complete when [`GhostFill::fill_overlapped`] runs its closure.
    /// The others are [`GhostFill::boxes_with_halo`].
    #[must_use]
    pub fn boxes_without_halo(&self) -> &[usize] {
        &self.without_halo
    }

    /// The boxes held with a ghost cell from another rank, ascending (none on one rank).
    #[must_use]
    pub fn boxes_with_halo(&self) -> &[usize] {
        &self.with_halo
    }

    /// The copies of [`GhostFill::fill`] whose sources are held, after checking the shape
    /// of `boxes` (`what` names them).
    fn fill_held(&self, boxes: &mut Boxes, what: &str) -> Result<()> {
        let Layout {
            data,
            signs,
            box_len,
            var_len,
        } = self.layout(boxes, what)?;
        let base = SharedBoxes(data.as_mut_ptr());
        self.per_box.par_iter().enumerate().for_each(|(b, copies)| {
            let base = &base;
            for c in copies {
                for (v, s) in signs.iter().enumerate() {
                    let src = c.src_box as usize * box_len + v * var_len + c.src as usize;
                    let dst = b * box_len + v * var_len + c.dst as usize;
                    // SAFETY: `src` and `dst` are below `nb · box_len` = the slice's length
                    // (offsets within a box of `n³` points, box and variable indices in range).
                    // Each task writes only the ghost cells of its own box `b` and reads only
                    // valid cells (of any box): the written and read sets are disjoint, and no
                    // two tasks write the same value, so there is no data race.
                    unsafe {
                        let value = *base.0.add(src);
                        *base.0.add(dst) = s[c.mirrored as usize] * value;
                    }
                }
            }
        });
        Ok(())
    }
}

impl GhostFill {
    /// Reverse mode of [`GhostFill::fill`]: adds the cotangent of every ghost cell of `bar`
    /// (with its parity sign) to the valid cell it was copied from, then sets the ghost
    /// cotangents to 0.
    pub(crate) fn fill_adjoint(&self, bar: &mut Boxes) -> Result<()> {
        if self.is_distributed() {
            return Err(one_rank_only("the reverse mode of the ghost fill"));
        }
        let Layout {
            data,
            signs,
            box_len,
            var_len,
        } = self.layout(bar, "cotangents of the ghost fill")?;
        let base = SharedBoxes(data.as_mut_ptr());
        self.per_source
            .par_iter()
            .enumerate()
            .for_each(|(b, copies)| {
                let base = &base;
                for c in copies {
                    for (v, s) in signs.iter().enumerate() {
                        let ghost = c.src_box as usize * box_len + v * var_len + c.dst as usize;
                        let valid = b * box_len + v * var_len + c.src as usize;
                        // SAFETY: as in `fill`, with the roles swapped: each task writes only
                        // valid cells of its own box `b` and reads only ghost cells (of any box),
                        // which nothing writes during this pass.
                        unsafe {
                            *base.0.add(valid) += s[c.mirrored as usize] * *base.0.add(ghost);
                        }
                    }
                }
            });
        self.zero(data, box_len, var_len);
        Ok(())
    }
}

impl GhostFill {
    /// Sets every ghost entry of `boxes` to 0 (e.g. of a cotangent whose ghost entries are to
    /// be ignored).
    ///
    /// # Errors
    /// [`GrError::Shape`] if `boxes` is not shaped as the grid's boxes.
    pub(crate) fn zero_ghosts(&self, boxes: &mut Boxes) -> Result<()> {
        let Layout {
            data,
            box_len,
            var_len,
            ..
        } = self.layout(boxes, "boxes whose ghosts to zero")?;
        self.zero(data, box_len, var_len);
        Ok(())
    }

    /// Sets the ghost entries of the boxes' values `data` to 0.
    fn zero(&self, data: &mut [f64], box_len: usize, var_len: usize) {
        if let Some(halo) = &self.halo {
            halo.zero(data, box_len, var_len);
        }
        data.par_chunks_mut(box_len.max(1))
            .zip(self.per_box.par_iter())
            .for_each(|(b, copies)| {
                for v in b.chunks_mut(var_len.max(1)) {
                    for c in copies {
                        v[c.dst as usize] = 0.0;
                    }
                }
            });
    }
}

/// The error of an operation that runs on one rank only.
pub(super) fn one_rank_only(what: &str) -> GrError {
    GrError::Parallel {
        problem: format!("{what} runs on one rank, and these boxes are split over several"),
        fix: "run it without mpirun".into(),
    }
}

/// Per variable, the sign of a copy mirrored on the axes of each bit mask (`[mask]`).
fn parity_signs(vars: &[String]) -> Vec<[f64; 8]> {
    vars.iter()
        .map(|v| {
            let p = parity(v);
            std::array::from_fn(|m| (0..3).filter(|d| m & (1 << d) != 0).map(|d| p[d]).product())
        })
        .collect()
}

/// The error of arrays `what` that are not in standard layout.
fn not_contiguous(what: &str) -> GrError {
    GrError::Shape {
        what: what.into(),
        expected: "standard layout".into(),
        got: "a non-contiguous array".into(),
    }
}

/// The values of a grid's boxes as [`GhostFill`] walks them.
pub(super) struct Layout<'a> {
    /// All values, box after box.
    pub(super) data: &'a mut [f64],
    /// Per variable, the sign of a copy mirrored on the axes of each bit mask.
    pub(super) signs: Vec<[f64; 8]>,
    /// Values per box.
    pub(super) box_len: usize,
    /// Values per variable of a box.
    pub(super) var_len: usize,
}

/// The data of all boxes, shared by the tasks of [`GhostFill::fill`] (see its safety note).
struct SharedBoxes(*mut f64);
// SAFETY: the tasks write disjoint ghost cells and read only valid cells, never written
// during the fill (see `GhostFill::fill`).
unsafe impl Sync for SharedBoxes {}

/// A cell of the Sommerfeld layers.
#[derive(Clone, Copy, Debug)]
struct SommerfeldCell {
    /// Its offset in its box's values of one variable, ghosts included.
    src: usize,
    /// Its offset in the right-hand side of one variable of its box (valid cells only).
    dst: usize,
    /// Its centre minus the condition's centre.
    loc: [f64; 3],
    /// One over the length of `loc`.
    inv_radius: f64,
    /// Where its derivatives are one-sided: bit `d` forward on axis `d`, bit `d + 3`
    /// backward.
    sided: u8,
}

impl SommerfeldCell {
    /// The first derivative along axis `d` as `factor / dx · Σ w · u(offset)`: the factor,
    /// the taps (offset in points along the axis, weight) and how many there are.
    fn d1_taps(&self, d: usize) -> (f64, [(isize, f64); 3], usize) {
        if self.sided & (1 << d) != 0 {
            (1.0, [(0, -1.5), (1, 2.0), (2, -0.5)], 3)
        } else if self.sided & (1 << (d + 3)) != 0 {
            (1.0, [(0, 1.5), (-1, -2.0), (-2, 0.5)], 3)
        } else {
            (0.5, [(1, 1.0), (-1, -1.0), (0, 0.0)], 2)
        }
    }
}

/// The Sommerfeld condition of a grid's boundaries: the valid cells it replaces the
/// right-hand side of, computed once.
#[derive(Clone, Debug)]
pub struct Sommerfeld {
    dx: f64,
    /// Points per box edge, ghosts included.
    n: usize,
    /// Valid cells per box edge.
    box_cells: usize,
    asymptotic: Vec<(String, f64)>,
    /// Per box, its cells in the Sommerfeld layers.
    cells: Vec<Vec<SommerfeldCell>>,
}

impl Sommerfeld {
    /// The cells within `layers` of a Sommerfeld face (`layers` = the ghost width, as in
    /// GRTeclyn), for the boxes `boxes` of `grid` (all of them, or those a rank holds) with
    /// `ghost` ghost cells.
    #[must_use]
    pub fn new(
        grid: &UniformGrid,
        boundaries: &Boundaries,
        layers: usize,
        ghost: usize,
        boxes: Range<usize>,
    ) -> Self {
        let (n, m) = (grid.box_cells + 2 * ghost, grid.box_cells);
        // Whether a box reaches within `layers` of a Sommerfeld face.
        let touches = |lo: [usize; 3]| {
            (0..3).any(|d| {
                (boundaries.lo[d] == Boundary::Sommerfeld && lo[d] < layers)
                    || (boundaries.hi[d] == Boundary::Sommerfeld
                        && lo[d] + m + layers > grid.cells[d])
            })
        };
        let cells = boxes
            .into_par_iter()
            .map(|b| {
                let lo = grid.box_lo(b);
                let mut v = Vec::new();
                if touches(lo) {
                    for i in 0..m {
                        for j in 0..m {
                            for k in 0..m {
                                let l = [i, j, k];
                                let c: [usize; 3] = std::array::from_fn(|d| lo[d] + l[d]);
                                let near = (0..3).any(|d| {
                                    (boundaries.lo[d] == Boundary::Sommerfeld && c[d] < layers)
                                        || (boundaries.hi[d] == Boundary::Sommerfeld
                                            && c[d] + layers >= grid.cells[d])
                                });
                                if !near {
                                    continue;
                                }
                                let mut sided = 0u8;
                                for (d, &cd) in c.iter().enumerate() {
                                    if cd == 0 && !boundaries.lo[d].is_transparent() {
                                        sided |= 1 << d;
                                    } else if cd + 1 == grid.cells[d]
                                        && !boundaries.hi[d].is_transparent()
                                    {
                                        sided |= 1 << (d + 3);
                                    }
                                }
                                let x = grid.position(c.map(|x| x as i64));
                                let loc: [f64; 3] =
                                    std::array::from_fn(|d| x[d] - boundaries.center[d]);
                                let radius =
                                    (loc[0] * loc[0] + loc[1] * loc[1] + loc[2] * loc[2]).sqrt();
                                let p = l.map(|v| v + ghost);
                                v.push(SommerfeldCell {
                                    src: (p[0] * n + p[1]) * n + p[2],
                                    dst: (l[0] * m + l[1]) * m + l[2],
                                    loc,
                                    inv_radius: 1.0 / radius,
                                    sided,
                                });
                            }
                        }
                    }
                }
                v
            })
            .collect();
        Sommerfeld {
            dx: grid.dx,
            n: grid.box_cells + 2 * ghost,
            box_cells: grid.box_cells,
            asymptotic: boundaries.asymptotic.clone(),
            cells,
        }
    }

    /// Checks that `state` and `rhs` are shaped as the grid's boxes and their right-hand
    /// side of the variables `vars`.
    fn check(&self, state: &Boxes, vars: &[usize], rhs_shape: &[usize]) -> Result<()> {
        let (n, m) = (self.n, self.box_cells);
        let expected = [self.cells.len(), vars.len(), m, m, m];
        if rhs_shape != expected
            || state.n_boxes() != self.cells.len()
            || state.n() != n
            || vars.iter().any(|&v| v >= state.vars.len())
        {
            return Err(GrError::Shape {
                what: "right-hand side and state for the Sommerfeld condition".into(),
                expected: format!(
                    "{expected:?} and {} boxes of {n}^3 points",
                    self.cells.len()
                ),
                got: format!(
                    "{rhs_shape:?} and {} boxes of {}^3 points",
                    state.n_boxes(),
                    state.n()
                ),
            });
        }
        Ok(())
    }

    /// Reverse mode of [`Sommerfeld::apply`]: takes the cotangents `rhs_bar` of the
    /// right-hand side at the Sommerfeld cells (setting them to 0 there, where the kernel's
    /// values were replaced) and adds their contributions to the cotangents `state_bar` of the
    /// state (ghosts included).
    pub(crate) fn apply_adjoint(
        &self,
        state_bar: &mut Boxes,
        vars: &[usize],
        mut rhs_bar: ndarray::ArrayViewMut5<f64>,
    ) -> Result<()> {
        let n = self.n;
        let n3 = n * n * n;
        let box_in = state_bar.vars.len() * n3;
        let m3 = self.box_cells.pow(3);
        let box_out = vars.len() * m3;
        self.check(state_bar, vars, rhs_bar.shape())?;
        if box_out == 0 || box_in == 0 {
            return Ok(());
        }
        let strides = [n * n, n, 1];
        let dx = self.dx;
        let (Some(ub), Some(kb)) = (state_bar.data.as_slice_mut(), rhs_bar.as_slice_mut()) else {
            return Err(not_contiguous("the Sommerfeld condition's cotangents"));
        };
        ub.par_chunks_mut(box_in)
            .zip(kb.par_chunks_mut(box_out))
            .zip(self.cells.par_iter())
            .for_each(|((ub, kb), cells)| {
                for (o, &v) in vars.iter().enumerate() {
                    let (ub, kb) = (&mut ub[v * n3..(v + 1) * n3], &mut kb[o * m3..(o + 1) * m3]);
                    for c in cells {
                        let k = std::mem::take(&mut kb[c.dst]) * c.inv_radius;
                        let mut add = |q: isize, w: f64| ub[(c.src as isize + q) as usize] += w * k;
                        add(0, -1.0);
                        for (d, &xd) in c.loc.iter().enumerate() {
                            // tmp += −d1 · x_d: the taps of d1 with weight −x_d.
                            let (factor, taps, len) = c.d1_taps(d);
                            let f = -xd * (factor / dx);
                            for &(q, w) in &taps[..len] {
                                add(q * strides[d] as isize, w * f);
                            }
                        }
                    }
                }
            });
        Ok(())
    }

    /// Replaces `rhs` (axes (box, variable, x, y, z) over the valid cells, the variables of
    /// `state` whose indices are `vars`) at the Sommerfeld cells by the radiative condition
    /// computed from `state` (ghosts filled).
    ///
    /// # Errors
    /// [`GrError::Shape`] if `rhs` or `state` is not shaped as the grid's boxes (or not in
    /// standard layout).
    pub fn apply(
        &self,
        state: &Boxes,
        vars: &[usize],
        mut rhs: ndarray::ArrayViewMut5<f64>,
    ) -> Result<()> {
        let asym: Vec<f64> = vars
            .iter()
            .map(|&v| {
                self.asymptotic
                    .iter()
                    .rev()
                    .find(|(name, _)| *name == state.vars[v])
                    .map_or(0.0, |(_, value)| *value)
            })
            .collect();
        let dx = self.dx;
        let n = self.n;
        let n3 = n * n * n;
        let strides = [n * n, n, 1];
        self.check(state, vars, rhs.shape())?;
        let (Some(u), Some(out)) = (state.data.as_slice(), rhs.as_slice_mut()) else {
            return Err(not_contiguous(
                "the Sommerfeld condition's state and right-hand side",
            ));
        };
        let m = self.box_cells;
        let box_in = state.vars.len() * n3;
        let m3 = m * m * m;
        let box_out = vars.len() * m3;
        if box_out == 0 {
            return Ok(());
        }
        out.par_chunks_mut(box_out)
            .zip(self.cells.par_iter())
            .enumerate()
            .for_each(|(b, (out, cells))| {
                let u = &u[b * box_in..(b + 1) * box_in];
                for (o, &v) in vars.iter().enumerate() {
                    let (u, out) = (&u[v * n3..(v + 1) * n3], &mut out[o * m3..(o + 1) * m3]);
                    for c in cells {
                        let at = |q: isize| u[(c.src as isize + q) as usize];
                        let mut tmp = 0.0;
                        for (d, &xd) in c.loc.iter().enumerate() {
                            let (factor, taps, len) = c.d1_taps(d);
                            let sum = taps[1..len].iter().fold(
                                taps[0].1 * at(taps[0].0 * strides[d] as isize),
                                |acc, &(q, w)| acc + w * at(q * strides[d] as isize),
                            );
                            tmp += -((factor / dx) * sum) * xd;
                        }
                        out[c.dst] = (asym[o] - at(0) + tmp) * c.inv_radius;
                    }
                }
            });
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every box that takes a ghost cell from box `p` is among `boxes_near(p)`: on grids with
    /// one, two and more boxes per axis, boxes smaller than the ghosts, and every kind of face.
    #[test]
    fn the_boxes_near_a_box_include_every_box_that_needs_it() {
        use Boundary::{Periodic as P, Reflective as R, Sommerfeld as S, Static as T};
        let faces = [
            ([P, P, P], [P, P, P]),
            ([R, S, T], [S, R, T]),
            ([P, R, S], [P, T, R]),
            ([S, S, S], [R, R, R]),
        ];
        let mut checked = 0;
        for (cells, box_cells, ghost) in [
            ([8, 8, 8], 4, 3),
            ([12, 4, 8], 4, 3),
            ([8, 8, 4], 2, 3),
            ([6, 6, 6], 2, 2),
            ([16, 8, 8], 8, 1),
        ] {
            let grid = UniformGrid::new(cells, 0.5, [0.0; 3], box_cells).unwrap();
            for (lo, hi) in faces {
                let boundaries = Boundaries {
                    lo,
                    hi,
                    ..Boundaries::periodic()
                };
                boundaries.check().unwrap();
                let near: Vec<Vec<usize>> = (0..grid.n_boxes())
                    .map(|p| boxes_near(&grid, p..p + 1, ghost))
                    .collect();
                for q in 0..grid.n_boxes() {
                    for c in ghost_sources(&grid, &boundaries, ghost, q) {
                        let p = c.src_box as usize;
                        assert!(
                            near[p].binary_search(&q).is_ok(),
                            "{cells:?} boxes of {box_cells}, {ghost} ghosts, {boundaries:?}: box \
                             {q} takes from box {p}, not among its near boxes {:?}",
                            near[p]
                        );
                        checked += 1;
                    }
                }
            }
        }
        assert!(checked > 10_000, "{checked}");
    }
}
