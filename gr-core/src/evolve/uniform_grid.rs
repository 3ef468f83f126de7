//! A uniform, cell-centred grid cut into cubic boxes of one size: the layout an evolution
//! runs on (AMReX's level 0 with a `max_grid_size` that divides the domain).

use std::ops::Range;

use crate::amr::{Centering, Hierarchy, IndexBox, Level, Patch};
use crate::boxes::{var_indices, Boxes};
use crate::error::{GrError, Result};
use crate::initial_data::BoxLayout;

/// A uniform grid of `cells` cells of spacing `dx` whose low corner is `prob_lo`, cut into
/// cubic boxes of `box_cells³` cells. Cell `(i, j, k)` has its centre at
/// `prob_lo + (i + ½, j + ½, k + ½)·dx` (AMReX). Box `(bx, by, bz)` holds the cells from
/// `box_cells·(bx, by, bz)` and is numbered `(bx·nby + by)·nbz + bz` (`z` fastest, as
/// [`BoxLayout`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UniformGrid {
    /// Cells along x, y, z.
    pub cells: [usize; 3],
    /// Cell size (the same on every axis).
    pub dx: f64,
    /// The low corner of the domain.
    pub prob_lo: [f64; 3],
    /// Cells per box edge.
    pub box_cells: usize,
}

impl UniformGrid {
    /// The grid; `box_cells` must divide every entry of `cells`.
    ///
    /// # Errors
    /// [`GrError::InvalidParameter`] if a size is 0, `box_cells` does not divide the cells on
    /// some axis, or `dx` or `prob_lo` is not finite (`dx` also > 0).
    pub fn new(cells: [usize; 3], dx: f64, prob_lo: [f64; 3], box_cells: usize) -> Result<Self> {
        let bad = |why: String| GrError::InvalidParameter {
            name: "uniform grid".into(),
            why,
        };
        if box_cells == 0 || cells.contains(&0) {
            return Err(bad(format!(
                "cells {cells:?} and box size {box_cells} must be > 0"
            )));
        }
        if let Some(d) = (0..3).find(|&d| !cells[d].is_multiple_of(box_cells)) {
            return Err(bad(format!(
                "boxes of {box_cells} cells do not tile the {} cells along axis {d}",
                cells[d]
            )));
        }
        if !(dx.is_finite() && dx > 0.0 && prob_lo.iter().all(|p| p.is_finite())) {
            return Err(bad(format!(
                "dx = {dx} must be finite and > 0 and prob_lo {prob_lo:?} finite"
            )));
        }
        Ok(UniformGrid {
            cells,
            dx,
            prob_lo,
            box_cells,
        })
    }

    /// The largest box edge `≤ max_box` that divides every entry of `cells` (1 at least).
    #[must_use]
    pub fn largest_box(cells: [usize; 3], max_box: usize) -> usize {
        let gcd = |mut a: usize, mut b: usize| {
            while b != 0 {
                (a, b) = (b, a % b);
            }
            a
        };
        let g = gcd(gcd(cells[0], cells[1]), cells[2]);
        (1..=max_box.min(g).max(1))
            .rev()
            .find(|b| g % b == 0)
            .unwrap_or(1)
    }

    /// Boxes along x, y, z.
    #[must_use]
    pub fn boxes_per_axis(&self) -> [usize; 3] {
        self.cells.map(|c| c / self.box_cells)
    }

    /// Number of boxes.
    #[must_use]
    pub fn n_boxes(&self) -> usize {
        self.boxes_per_axis().iter().product()
    }

    /// Number of cells.
    #[must_use]
    pub fn n_cells(&self) -> usize {
        self.cells.iter().product()
    }

    /// The cell index of the first cell of box `b` (`b < n_boxes`).
    #[must_use]
    pub fn box_lo(&self, b: usize) -> [usize; 3] {
        let n = self.boxes_per_axis();
        let (bx, rest) = (b / (n[1] * n[2]), b % (n[1] * n[2]));
        [bx, rest / n[2], rest % n[2]].map(|i| i * self.box_cells)
    }

    /// The box holding cell `c` and the cell's index within that box's cells.
    #[must_use]
    pub fn locate(&self, c: [usize; 3]) -> (usize, [usize; 3]) {
        let n = self.boxes_per_axis();
        let b = c.map(|i| i / self.box_cells);
        (
            (b[0] * n[1] + b[1]) * n[2] + b[2],
            c.map(|i| i % self.box_cells),
        )
    }

    /// The centre of cell `c` (any integer index, also outside the domain).
    #[must_use]
    pub fn position(&self, c: [i64; 3]) -> [f64; 3] {
        std::array::from_fn(|d| self.prob_lo[d] + (c[d] as f64 + 0.5) * self.dx)
    }

    /// The index box of the domain's cells, `0 ..= cells − 1`.
    #[must_use]
    pub fn domain(&self) -> IndexBox {
        IndexBox {
            lo: [0; 3],
            hi: self.cells.map(|c| c as i64 - 1),
        }
    }

    /// The high corner of the domain.
    #[must_use]
    pub fn prob_hi(&self) -> [f64; 3] {
        std::array::from_fn(|d| self.prob_lo[d] + self.cells[d] as f64 * self.dx)
    }

    /// The boxes of the grid with `ghost` ghost cells on every face as a [`BoxLayout`], for
    /// sampling initial data at every cell centre of the boxes, ghosts included.
    ///
    /// # Errors
    /// As [`BoxLayout::tiled`].
    pub fn layout(&self, ghost: usize) -> Result<BoxLayout> {
        let g = ghost as f64;
        BoxLayout::tiled(
            self.prob_lo.map(|p| p + (0.5 - g) * self.dx),
            self.dx,
            self.box_cells + 2 * ghost,
            ghost,
            self.boxes_per_axis(),
        )
    }

    /// The state of a level that covers the whole domain, as boxes of this grid with
    /// `ghost` ghost cells (left 0: an evolution fills them) and the variables `vars`.
    ///
    /// # Errors
    /// [`GrError::Shape`] if the level's domain or spacing is not this grid's, or a cell of
    /// the domain is in no patch (naming it); [`GrError::MissingField`] for a variable the
    /// hierarchy lacks.
    pub fn boxes_from_level(
        &self,
        h: &Hierarchy,
        level: usize,
        ghost: usize,
        vars: &[&str],
    ) -> Result<Boxes> {
        self.boxes_from_level_in(h, level, ghost, vars, 0..self.n_boxes())
    }

    /// The cells of box `b` as an index box.
    #[must_use]
    pub fn index_box(&self, b: usize) -> IndexBox {
        let lo = self.box_lo(b).map(|c| c as i64);
        IndexBox {
            lo,
            hi: lo.map(|c| c + self.box_cells as i64 - 1),
        }
    }

    /// [`UniformGrid::boxes_from_level`] of the boxes `boxes` of the grid only (a rank's),
    /// from a level whose patches cover them (e.g. read by
    /// [`plotfile::read_levels_covering`](crate::plotfile::read_levels_covering)).
    ///
    /// # Errors
    /// As [`UniformGrid::boxes_from_level`], for the cells of `boxes`; [`GrError::Shape`] if
    /// `boxes` are not boxes of the grid.
    pub fn boxes_from_level_in(
        &self,
        h: &Hierarchy,
        level: usize,
        ghost: usize,
        vars: &[&str],
        boxes: Range<usize>,
    ) -> Result<Boxes> {
        let shape_err = |what: String, expected: String, got: String| GrError::Shape {
            what,
            expected,
            got,
        };
        let lev = h.levels.get(level).ok_or_else(|| {
            shape_err(
                "levels of the file".into(),
                format!("a level {level}"),
                format!("{} levels", h.levels.len()),
            )
        })?;
        let domain = self.domain();
        if lev.domain != domain || (lev.dx - self.dx).abs() > 1e-12 * self.dx {
            return Err(shape_err(
                format!("level {level} of the file"),
                format!("domain {domain} with dx = {}", self.dx),
                format!("domain {} with dx = {}", lev.domain, lev.dx),
            ));
        }
        if boxes.end > self.n_boxes() {
            return Err(shape_err(
                "boxes to take from the level".into(),
                format!("boxes of 0..{}", self.n_boxes()),
                format!("{boxes:?}"),
            ));
        }
        let idx = var_indices(&h.vars, vars, "the evolution")?;
        let (n, m) = (self.box_cells + 2 * ghost, self.box_cells);
        let mut out = Boxes::new(
            ndarray::Array5::zeros((boxes.len(), vars.len(), n, n, n)),
            vars.iter().map(|v| v.to_string()).collect(),
        )?;
        // Per box taken, which of its cells a patch has set (x, y, z, z fastest).
        let mut covered = vec![false; boxes.len() * m * m * m];
        for patch in &lev.patches {
            let Some(part) = patch.bx.intersect(&domain) else {
                continue;
            };
            for i in part.lo[0]..=part.hi[0] {
                for j in part.lo[1]..=part.hi[1] {
                    for k in part.lo[2]..=part.hi[2] {
                        let c = [i, j, k].map(|v| v as usize);
                        let (b, l) = self.locate(c);
                        if !boxes.contains(&b) {
                            continue;
                        }
                        let ob = b - boxes.start;
                        let q: [usize; 3] = std::array::from_fn(|d| c[d] - patch.bx.lo[d] as usize);
                        for (v, &src) in idx.iter().enumerate() {
                            out.data[[ob, v, l[0] + ghost, l[1] + ghost, l[2] + ghost]] =
                                patch.data[[src, q[0], q[1], q[2]]];
                        }
                        covered[((ob * m + l[0]) * m + l[1]) * m + l[2]] = true;
                    }
                }
            }
        }
        if let Some(miss) = covered.iter().position(|c| !c) {
            let (ob, rest) = (miss / (m * m * m), miss % (m * m * m));
            let lo = self.box_lo(boxes.start + ob);
            return Err(shape_err(
                format!("level {level} of the file"),
                "patches that cover the whole domain".into(),
                format!(
                    "no patch holds cell ({}, {}, {})",
                    lo[0] + rest / (m * m),
                    lo[1] + rest / m % m,
                    lo[2] + rest % m
                ),
            ));
        }
        Ok(out)
    }

    /// The valid cells of `boxes` (the grid's boxes from box `first`, with `ghost` ghost
    /// cells; `first = 0` and every box on one rank) as a one-level hierarchy at time `time`,
    /// step `step`: one patch per box, in box order.
    ///
    /// # Errors
    /// [`GrError::Shape`] if `boxes` are not boxes of this grid from `first`.
    pub fn to_hierarchy(
        &self,
        boxes: &Boxes,
        first: usize,
        ghost: usize,
        time: f64,
        step: u64,
    ) -> Result<Hierarchy> {
        let n = self.box_cells + 2 * ghost;
        if first + boxes.n_boxes() > self.n_boxes() || boxes.n() != n {
            return Err(GrError::Shape {
                what: "state of the evolution".into(),
                expected: format!(
                    "at most {} boxes of {n}^3 points from box {first}",
                    self.n_boxes() - first.min(self.n_boxes())
                ),
                got: format!("{} boxes of {}^3 points", boxes.n_boxes(), boxes.n()),
            });
        }
        let b = self.box_cells;
        let patches = (0..boxes.n_boxes())
            .map(|bi| {
                let lo = self.box_lo(first + bi).map(|v| v as i64);
                let bx = IndexBox {
                    lo,
                    hi: lo.map(|v| v + b as i64 - 1),
                };
                let data = boxes
                    .data
                    .slice(ndarray::s![
                        bi,
                        ..,
                        ghost..ghost + b,
                        ghost..ghost + b,
                        ghost..ghost + b
                    ])
                    .to_owned();
                Patch { bx, data }
            })
            .collect();
        Ok(Hierarchy {
            vars: boxes.vars.clone(),
            time,
            prob_lo: self.prob_lo,
            prob_hi: self.prob_hi(),
            centering: Centering::Cell,
            ref_ratios: Vec::new(),
            levels: vec![Level {
                dx: self.dx,
                domain: self.domain(),
                step,
                patches,
            }],
        })
    }
}
