//! Sampling initial data onto a layout of boxes.

use ndarray::parallel::prelude::*;
use ndarray::{Array5, Axis};

use super::InitialData;
use crate::boxes::{Boxes, CCZ4_VARS};
use crate::error::{GrError, Result};

/// A regular layout of cubic boxes on one grid of spacing `dx`.
///
/// Box `(bx, by, bz)` has its first point at `origin + dx · step · (bx, by, bz)` and point
/// `(a, b, c)` at `box origin + dx · (a, b, c)`, `a, b, c < n` (ghosts included). Boxes are
/// numbered `((bx · boxes[1]) + by) · boxes[2] + bz` (`z` fastest, like the point axes of
/// [`Boxes`]). With `step = n − 2·ghost` the interiors tile space without overlap or gap
/// ([`BoxLayout::tiled`]); with `step = n` whole boxes abut.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BoxLayout {
    /// Position of point (0, 0, 0) of box 0 (a ghost point when there are ghosts).
    pub origin: [f64; 3],
    /// Grid spacing.
    pub dx: f64,
    /// Points per box edge, ghosts included.
    pub n: usize,
    /// Number of boxes along x, y, z.
    pub boxes: [usize; 3],
    /// Points between the origins of neighbouring boxes.
    pub step: usize,
}

impl BoxLayout {
    /// One box of `n³` points with its first point at `origin`.
    #[must_use]
    pub fn single(origin: [f64; 3], dx: f64, n: usize) -> Self {
        BoxLayout {
            origin,
            dx,
            n,
            boxes: [1, 1, 1],
            step: n,
        }
    }

    /// `boxes` boxes of `n³` points whose interiors (all but `ghost` layers on each face) tile
    /// space: `step = n − 2·ghost`. `origin` is the first (ghost) point of box 0.
    ///
    /// # Errors
    /// [`GrError::InvalidParameter`] if `n ≤ 2·ghost` or the layout is otherwise invalid
    /// ([`BoxLayout::validate`]).
    pub fn tiled(
        origin: [f64; 3],
        dx: f64,
        n: usize,
        ghost: usize,
        boxes: [usize; 3],
    ) -> Result<Self> {
        let step = n
            .checked_sub(ghost.saturating_mul(2))
            .filter(|s| *s > 0)
            .ok_or_else(|| GrError::InvalidParameter {
                name: "box layout".into(),
                why: format!(
                    "n = {n} points per edge leaves no interior with {ghost} ghosts per face"
                ),
            })?;
        let layout = BoxLayout {
            origin,
            dx,
            n,
            boxes,
            step,
        };
        layout.validate()?;
        Ok(layout)
    }

    /// Total number of boxes.
    #[must_use]
    pub fn n_boxes(&self) -> usize {
        self.boxes[0]
            .saturating_mul(self.boxes[1])
            .saturating_mul(self.boxes[2])
    }

    /// The position of point (0, 0, 0) of box `b` (`None` if `b` is out of range).
    #[must_use]
    pub fn box_origin(&self, b: usize) -> Option<[f64; 3]> {
        if b >= self.n_boxes() {
            return None;
        }
        let bz = b % self.boxes[2];
        let by = (b / self.boxes[2]) % self.boxes[1];
        let bx = b / (self.boxes[2] * self.boxes[1]);
        let off = |o: f64, k: usize| o + self.dx * (k * self.step) as f64;
        Some([
            off(self.origin[0], bx),
            off(self.origin[1], by),
            off(self.origin[2], bz),
        ])
    }

    /// Checks that `dx > 0`, the origin is finite, `n ≥ 1`, `step ≥ 1`, every `boxes[i] ≥ 1`
    /// and the data fit in memory addressing.
    ///
    /// # Errors
    /// [`GrError::InvalidParameter`] naming what is wrong.
    pub fn validate(&self) -> Result<()> {
        let bad = |why: String| {
            Err(GrError::InvalidParameter {
                name: "box layout".into(),
                why,
            })
        };
        if !(self.dx.is_finite() && self.dx > 0.0) {
            return bad(format!("dx = {} must be finite and > 0", self.dx));
        }
        if !self.origin.iter().all(|c| c.is_finite()) {
            return bad(format!("origin {:?} is not finite", self.origin));
        }
        if self.n == 0 || self.step == 0 || self.boxes.contains(&0) {
            return bad(format!(
                "n = {}, step = {} and boxes = {:?} must all be >= 1",
                self.n, self.step, self.boxes
            ));
        }
        let total = self
            .boxes
            .iter()
            .chain([&self.n, &self.n, &self.n, &CCZ4_VARS.len(), &8])
            .try_fold(1usize, |acc, &k| acc.checked_mul(k))
            .filter(|&bytes| bytes <= isize::MAX as usize);
        if total.is_none() {
            return bad(format!(
                "{:?} boxes of {}^3 points x 25 variables is too large",
                self.boxes, self.n
            ));
        }
        Ok(())
    }
}

/// What [`sample_boxes`] does at points closer than [`Excision::radius`] to a singularity
/// (as measured by [`InitialData::singularity_distance`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum ExcisionPolicy {
    /// Fail with [`GrError::InvalidParameter`] naming the first such point (default).
    #[default]
    Error,
    /// Fill them with the regularised data [`InitialData::ccz4_regularised`] at radius
    /// `radius` (e.g. Kerr–Schild `r` or the puncture distances clamped to `radius`): finite,
    /// but not a solution of the constraints there.
    Clamp,
}

/// The excision rule of [`sample_boxes`].
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Excision {
    /// Points with `singularity_distance < radius` are excised (0: none are).
    pub radius: f64,
    /// What to do with them.
    pub policy: ExcisionPolicy,
}

impl Excision {
    /// No excision radius (points where the data do not exist still fail).
    #[must_use]
    pub fn none() -> Self {
        Excision::default()
    }

    /// Points closer than `radius` to a singularity are an error.
    #[must_use]
    pub fn error(radius: f64) -> Self {
        Excision {
            radius,
            policy: ExcisionPolicy::Error,
        }
    }

    /// Points closer than `radius` to a singularity get the data regularised at `radius`.
    #[must_use]
    pub fn clamp(radius: f64) -> Self {
        Excision {
            radius,
            policy: ExcisionPolicy::Clamp,
        }
    }
}

/// Initial data sampled onto boxes.
#[derive(Clone, Debug, PartialEq)]
pub struct SampledBoxes {
    /// The 25 CCZ4 variables ([`CCZ4_VARS`]) of every box.
    pub boxes: Boxes,
    /// Position of point (0, 0, 0) of each box, in box order.
    pub origins: Vec<[f64; 3]>,
}

/// Evaluates `data` at every point of `layout` (boxes in parallel with rayon).
///
/// # Errors
/// [`GrError::InvalidParameter`] for an invalid layout or excision radius, for a point closer
/// than the excision radius to a singularity under [`ExcisionPolicy::Error`] (naming the box,
/// the point index and its coordinates), or where the data do not exist;
/// [`GrError::NonFinite`] for a non-finite value. The error reported is that of the first box
/// (in box order) that failed.
pub fn sample_boxes<I: InitialData + ?Sized>(
    data: &I,
    layout: &BoxLayout,
    excision: &Excision,
) -> Result<SampledBoxes> {
    layout.validate()?;
    if !(excision.radius.is_finite() && excision.radius >= 0.0) {
        return Err(GrError::InvalidParameter {
            name: "excision radius".into(),
            why: format!("{} must be finite and >= 0", excision.radius),
        });
    }
    let n = layout.n;
    let nb = layout.n_boxes();
    let origins: Vec<[f64; 3]> = (0..nb).filter_map(|b| layout.box_origin(b)).collect();
    let mut values = Array5::<f64>::zeros((nb, CCZ4_VARS.len(), n, n, n));
    let results: Vec<Result<()>> = values
        .axis_iter_mut(Axis(0))
        .into_par_iter()
        .enumerate()
        .map(|(b, mut boxv)| {
            let o = origins[b];
            for i in 0..n {
                for j in 0..n {
                    for k in 0..n {
                        let x = [
                            o[0] + layout.dx * i as f64,
                            o[1] + layout.dx * j as f64,
                            o[2] + layout.dx * k as f64,
                        ];
                        let d = data.singularity_distance(x);
                        let point = if d < excision.radius {
                            match excision.policy {
                                ExcisionPolicy::Error => {
                                    return Err(GrError::InvalidParameter {
                                        name: "excision".into(),
                                        why: format!(
                                            "point (x, y, z) = ({}, {}, {}) (box {b}, index ({i}, {j}, {k})) is at distance {d} < excision radius {} from a singularity; move the grid, lower the radius or fill with ExcisionPolicy::Clamp",
                                            x[0], x[1], x[2], excision.radius
                                        ),
                                    });
                                }
                                ExcisionPolicy::Clamp => data.ccz4_regularised(x, excision.radius),
                            }
                        } else {
                            data.ccz4_at(x)
                        };
                        let point = point.map_err(|e| match e {
                            GrError::InvalidParameter { name, why } => GrError::InvalidParameter {
                                name,
                                why: format!("box {b}, index ({i}, {j}, {k}): {why}"),
                            },
                            other => other,
                        })?;
                        for (v, value) in point.to_array().into_iter().enumerate() {
                            if !value.is_finite() {
                                return Err(GrError::NonFinite {
                                    origin: "initial data".into(),
                                    var: CCZ4_VARS[v].into(),
                                    boxi: b,
                                    x: i,
                                    y: j,
                                    z: k,
                                    value,
                                });
                            }
                            boxv[[v, i, j, k]] = value;
                        }
                    }
                }
            }
            Ok(())
        })
        .collect();
    results.into_iter().collect::<Result<Vec<()>>>()?;
    let boxes = Boxes::new(values, CCZ4_VARS.iter().map(|s| s.to_string()).collect())?;
    Ok(SampledBoxes { boxes, origins })
}
