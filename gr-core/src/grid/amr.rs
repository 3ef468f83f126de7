//! Levels of mesh refinement: the data model of AMReX plotfiles and Chombo HDF5 files.
//!
//! A [`Hierarchy`] is a set of [`Level`]s, coarsest first, with named variables. A level is
//! a set of [`Patch`]es on one index space with one grid spacing `dx`; each patch is an
//! [`IndexBox`] (inclusive corners, as AMReX and Chombo write them) and its values, axes
//! (variable, x, y, z) in standard layout (z fastest, as in [`crate::Boxes`]).
//!
//! Where a value sits follows from the [`Centering`]: index `i` of a level with spacing `dx`
//! lies at `prob_lo + (i + ½)·dx` for cell-centred data (AMReX, Chombo) and at
//! `prob_lo + i·dx` for vertex data (GRTL box files). Refinement by `r` maps fine index `i`
//! to coarse index `⌊i / r⌋` for cells and `i / r` (when `r` divides `i`) for vertices.

use ndarray::Array4;

use crate::boxes::var_indices;
use crate::error::{GrError, Result};

/// Where the values of a level sit.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Centering {
    /// At cell centres, `prob_lo + (i + ½)·dx` (AMReX, Chombo).
    Cell,
    /// At the vertices, `prob_lo + i·dx` (GRTL box files).
    Vertex,
}

impl Centering {
    /// The offset of index 0 from `prob_lo`, in units of `dx`: ½ for cells, 0 for vertices.
    #[must_use]
    pub fn offset(self) -> f64 {
        match self {
            Centering::Cell => 0.5,
            Centering::Vertex => 0.0,
        }
    }
}

/// A box of indices with inclusive corners `lo ..= hi` on each axis.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct IndexBox {
    /// The smallest index on each axis.
    pub lo: [i64; 3],
    /// The largest index on each axis (inclusive).
    pub hi: [i64; 3],
}

impl IndexBox {
    /// The box `lo ..= hi`.
    ///
    /// # Errors
    /// [`GrError::InvalidParameter`] if `hi < lo` on some axis.
    pub fn new(lo: [i64; 3], hi: [i64; 3]) -> Result<Self> {
        if (0..3).any(|d| hi[d] < lo[d]) {
            return Err(GrError::InvalidParameter {
                name: "index box".into(),
                why: format!("hi {hi:?} is below lo {lo:?} on some axis"),
            });
        }
        Ok(IndexBox { lo, hi })
    }

    /// Points along each axis.
    #[must_use]
    pub fn shape(&self) -> [usize; 3] {
        std::array::from_fn(|d| (self.hi[d] - self.lo[d] + 1) as usize)
    }

    /// Number of points.
    #[must_use]
    pub fn n_points(&self) -> usize {
        self.shape().iter().product()
    }

    /// Whether the point `p` lies in the box.
    #[must_use]
    pub fn contains(&self, p: [i64; 3]) -> bool {
        (0..3).all(|d| self.lo[d] <= p[d] && p[d] <= self.hi[d])
    }

    /// Whether `other` lies entirely inside this box.
    #[must_use]
    pub fn contains_box(&self, other: &IndexBox) -> bool {
        self.contains(other.lo) && self.contains(other.hi)
    }

    /// The common part of two boxes, if any.
    #[must_use]
    pub fn intersect(&self, other: &IndexBox) -> Option<IndexBox> {
        let lo = std::array::from_fn(|d| self.lo[d].max(other.lo[d]));
        let hi = std::array::from_fn(|d| self.hi[d].min(other.hi[d]));
        IndexBox::new(lo, hi).ok()
    }

    /// The box grown by `g` points on every face (shrunk for negative `g`).
    #[must_use]
    pub fn grow(&self, g: i64) -> IndexBox {
        IndexBox {
            lo: self.lo.map(|l| l - g),
            hi: self.hi.map(|h| h + g),
        }
    }

    /// The box grown by `g[d]` points on both faces normal to axis `d` (shrunk where `g[d]` is
    /// negative): [`IndexBox::grow`] with a different width per axis.
    #[must_use]
    pub fn grow_by(&self, g: [i64; 3]) -> IndexBox {
        IndexBox {
            lo: std::array::from_fn(|d| self.lo[d] - g[d]),
            hi: std::array::from_fn(|d| self.hi[d] + g[d]),
        }
    }

    /// The cells of the box refined by `r` (cell-centred: each cell becomes `r³` cells).
    #[must_use]
    pub fn refine(&self, r: i64) -> IndexBox {
        IndexBox {
            lo: self.lo.map(|l| l * r),
            hi: self.hi.map(|h| h * r + r - 1),
        }
    }

    /// The cells of the coarser level, refined by `r`, that cover this box (cell-centred).
    #[must_use]
    pub fn coarsen(&self, r: i64) -> IndexBox {
        IndexBox {
            lo: self.lo.map(|l| l.div_euclid(r)),
            hi: self.hi.map(|h| h.div_euclid(r)),
        }
    }
}

impl std::fmt::Display for IndexBox {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let [a, b, c] = self.lo;
        let [x, y, z] = self.hi;
        write!(f, "({a},{b},{c})..=({x},{y},{z})")
    }
}

/// One patch of a level: its index box and its values, axes (variable, x, y, z).
#[derive(Clone, Debug, PartialEq)]
pub struct Patch {
    /// The indices the values cover.
    pub bx: IndexBox,
    /// Values, axes (variable, x, y, z), standard layout, shape (variables, `bx.shape()`).
    pub data: Array4<f64>,
}

impl Patch {
    /// A patch of `n_vars` variables over `bx`, all zero.
    #[must_use]
    pub fn zeros(bx: IndexBox, n_vars: usize) -> Self {
        let [a, b, c] = bx.shape();
        Patch {
            bx,
            data: Array4::zeros((n_vars, a, b, c)),
        }
    }

    /// The value of variable `v` at index `p` of the level, if `p` is in the patch.
    #[must_use]
    pub fn get(&self, v: usize, p: [i64; 3]) -> Option<f64> {
        if !self.bx.contains(p) {
            return None;
        }
        let [i, j, k] = std::array::from_fn(|d| (p[d] - self.bx.lo[d]) as usize);
        self.data.get((v, i, j, k)).copied()
    }
}

/// One level of refinement: patches on one index space with spacing `dx`.
#[derive(Clone, Debug, PartialEq)]
pub struct Level {
    /// Grid spacing (the same on every axis).
    pub dx: f64,
    /// The index box of the whole problem domain at this level's resolution.
    pub domain: IndexBox,
    /// The level's step count, as the file records it (0 where it records none).
    pub step: u64,
    /// The patches, in file order.
    pub patches: Vec<Patch>,
}

impl Level {
    /// The value of variable `v` at index `p` from the first patch that holds `p`.
    #[must_use]
    pub fn get(&self, v: usize, p: [i64; 3]) -> Option<f64> {
        self.patches.iter().find_map(|q| q.get(v, p))
    }

    /// The level's spacing, domain and step, with no patches.
    #[must_use]
    pub fn clone_geometry(&self) -> Level {
        Level {
            dx: self.dx,
            domain: self.domain,
            step: self.step,
            patches: Vec::new(),
        }
    }

    /// Number of points in all patches.
    #[must_use]
    pub fn n_points(&self) -> usize {
        self.patches.iter().map(|p| p.bx.n_points()).sum()
    }
}

/// Levels of mesh refinement with named variables, coarsest first.
#[derive(Clone, Debug, PartialEq)]
pub struct Hierarchy {
    /// The name of each entry of the patches' variable axis.
    pub vars: Vec<String>,
    /// Simulation time.
    pub time: f64,
    /// The low corner of the problem domain.
    pub prob_lo: [f64; 3],
    /// The high corner of the problem domain.
    pub prob_hi: [f64; 3],
    /// Where the values sit.
    pub centering: Centering,
    /// Refinement ratio from level `l` to `l + 1` (one entry fewer than `levels`).
    pub ref_ratios: Vec<usize>,
    /// The levels, coarsest first.
    pub levels: Vec<Level>,
}

impl Hierarchy {
    /// Index of a variable on the variable axis.
    #[must_use]
    pub fn var_index(&self, name: &str) -> Option<usize> {
        self.vars.iter().position(|v| v == name)
    }

    /// The physical position of index `p` on level `l`.
    ///
    /// # Panics
    /// If `l` is not a level of the hierarchy.
    #[must_use]
    pub fn position(&self, l: usize, p: [i64; 3]) -> [f64; 3] {
        let dx = self.levels[l].dx;
        let o = self.centering.offset();
        std::array::from_fn(|d| self.prob_lo[d] + (p[d] as f64 + o) * dx)
    }

    /// The hierarchy with only the variables `names`, in that order.
    ///
    /// # Errors
    /// [`GrError::MissingField`] naming the first variable the hierarchy lacks (`what` says
    /// who needs it) and the variables it has.
    pub fn select(&self, names: &[&str], what: &str) -> Result<Hierarchy> {
        let idx = var_indices(&self.vars, names, what)?;
        let levels = self
            .levels
            .iter()
            .map(|l| Level {
                patches: l
                    .patches
                    .iter()
                    .map(|p| Patch {
                        bx: p.bx,
                        data: p.data.select(ndarray::Axis(0), &idx),
                    })
                    .collect(),
                ..l.clone_geometry()
            })
            .collect();
        Ok(Hierarchy {
            vars: names.iter().map(|n| (*n).to_string()).collect(),
            levels,
            ..self.clone_geometry()
        })
    }

    /// The refinement ratios between consecutive entries of `levels` (increasing level
    /// numbers of this hierarchy): the products of the ratios in between.
    ///
    /// # Errors
    /// [`GrError::InvalidParameter`] if `levels` is not increasing or names a level the
    /// hierarchy does not have.
    pub fn ratios_between(&self, levels: &[usize]) -> Result<Vec<usize>> {
        if let Some(&l) = levels.iter().find(|&&l| l >= self.levels.len()) {
            return Err(GrError::InvalidParameter {
                name: "level".into(),
                why: format!(
                    "{l} does not exist (the data has {} levels)",
                    self.levels.len()
                ),
            });
        }
        levels
            .windows(2)
            .map(|w| {
                if w[1] <= w[0] {
                    return Err(GrError::InvalidParameter {
                        name: "levels".into(),
                        why: format!("{levels:?} must be increasing"),
                    });
                }
                Ok(self.ref_ratios[w[0]..w[1]].iter().product())
            })
            .collect()
    }

    /// The hierarchy's geometry and time, with no variables and no levels.
    #[must_use]
    pub fn clone_geometry(&self) -> Hierarchy {
        Hierarchy {
            vars: Vec::new(),
            time: self.time,
            prob_lo: self.prob_lo,
            prob_hi: self.prob_hi,
            centering: self.centering,
            ref_ratios: self.ref_ratios.clone(),
            levels: Vec::new(),
        }
    }

    /// Checks that the shapes agree: every patch holds one entry per variable over its box,
    /// variable names are unique, and there is one refinement ratio between each two levels.
    ///
    /// # Errors
    /// [`GrError::Shape`] naming the level and patch that disagrees, or
    /// [`GrError::InvalidParameter`] for a repeated name or a missing ratio.
    pub fn check(&self) -> Result<()> {
        if let Some((i, v)) = self
            .vars
            .iter()
            .enumerate()
            .find(|(i, v)| self.vars[..*i].contains(v))
        {
            return Err(GrError::InvalidParameter {
                name: "variable names".into(),
                why: format!("'{v}' is given twice (the second time as entry {i})"),
            });
        }
        if self.ref_ratios.len() + 1 != self.levels.len().max(1) {
            return Err(GrError::InvalidParameter {
                name: "refinement ratios".into(),
                why: format!(
                    "{} levels need {} ratios, got {}",
                    self.levels.len(),
                    self.levels.len().saturating_sub(1),
                    self.ref_ratios.len()
                ),
            });
        }
        for (l, level) in self.levels.iter().enumerate() {
            for (b, p) in level.patches.iter().enumerate() {
                let [x, y, z] = p.bx.shape();
                let want = [self.vars.len(), x, y, z];
                if p.data.shape() != want {
                    return Err(GrError::Shape {
                        what: format!("level {l}, patch {b} {}", p.bx),
                        expected: format!("{want:?} (variable, x, y, z)"),
                        got: format!("{:?}", p.data.shape()),
                    });
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refine_and_coarsen_are_inverse_on_cells() {
        let b = IndexBox::new([-3, 0, 5], [4, 7, 9]).unwrap();
        assert_eq!(b.refine(2).coarsen(2), b);
        assert_eq!(b.refine(2).shape(), [16, 16, 10]);
        // The fine cells of coarse cell -1 are -2 and -1.
        assert_eq!(
            IndexBox::new([-2; 3], [-1; 3]).unwrap().coarsen(2).lo,
            [-1; 3]
        );
    }

    #[test]
    fn intersection_and_growth() {
        let a = IndexBox::new([0; 3], [7; 3]).unwrap();
        let b = IndexBox::new([4, 4, 8], [9; 3]).unwrap();
        assert_eq!(a.intersect(&b), None);
        let c = a.grow(1).intersect(&b).unwrap();
        assert_eq!((c.lo, c.hi), ([4, 4, 8], [8, 8, 8]));
        assert!(a.grow(2).contains_box(&a));
        assert_eq!(a.grow_by([2; 3]), a.grow(2));
        let d = a.grow_by([1, 0, -2]);
        assert_eq!((d.lo, d.hi), ([-1, 0, 2], [8, 7, 5]));
        assert!(IndexBox::new([1; 3], [0; 3]).is_err());
    }
}
