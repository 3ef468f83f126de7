//! From a level of mesh refinement to boxes and back.
//!
//! The kernels read [`Boxes`] of `N³` points, the interior with `g` ghost points on each
//! face. [`cut`] covers each patch of a level with cubic tiles of `interior³` points
//! (the last tile on an axis shifted back to end at the patch's edge, so tiles of one patch
//! may overlap; a patch narrower than a tile is covered by one tile that reaches beyond it),
//! grown by the ghost width, and fills each box from the level's patches. A point no patch
//! holds (outside the level's valid region) is filled, on request, from the next coarser level
//! by 4th-order Lagrange interpolation ([`Fill::Coarse`]), otherwise with the flat state
//! ([`Fill::Flat`]: χ = h_ii = α = 1, every other variable 0). Each point's [`Source`] is
//! recorded, so a result is kept only where a kernel's stencil read no flat-filled point
//! ([`LevelBoxes::valid_interior`]). [`paste`] puts per-box results on the interior back onto
//! the level's patches.
//!
//! Cell-centred and vertex data differ in where a fine point sits over the coarse level
//! (see [`crate::amr`]): fine index `i` is at coarse index coordinate `(i + ½)/r − ½` for
//! cells and `i/r` for vertices; [`Fill::Coarse`] and [`restrict`] follow the hierarchy's
//! [`Centering`].

use ndarray::{s, Array3, Array4, Array5, ArrayView5, Axis, Slice};
use rayon::prelude::*;

use crate::amr::{Centering, Hierarchy, IndexBox, Level, Patch};
use crate::boxes::{var_indices, Boxes};
use crate::error::{GrError, Result};
use crate::interp::Interp;

/// How points outside a level's patches are filled.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Fill {
    /// With the flat state (χ = h11 = h22 = h33 = lapse = 1, everything else 0); results
    /// whose stencil reads such a point are dropped.
    #[default]
    Flat,
    /// By 4th-order Lagrange interpolation from the next coarser level where it has the 4³
    /// points around (as [`Fill::Flat`] where it does not, and on level 0).
    Coarse,
}

/// Where the value at a point of a box came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Source {
    /// A patch of the level.
    Level,
    /// Interpolated from the coarser level ([`Fill::Coarse`]).
    Coarse,
    /// The flat state ([`Fill::Flat`]): no data.
    Flat,
}

/// The tiles of one level: the boxes, and where each came from.
#[derive(Clone, Debug)]
pub struct LevelBoxes {
    /// The boxes, `interior + 2·ghost` points per edge, the hierarchy's variables.
    pub boxes: Boxes,
    /// The index box of each box's interior on the level.
    pub tiles: Vec<IndexBox>,
    /// The patch each tile covers (its interior lies in this patch where the patch allows).
    pub patch_of: Vec<usize>,
    /// Ghost points per face.
    pub ghost: usize,
    /// Grid spacing of the level.
    pub dx: f64,
    /// The physical position of point (0, 0, 0) (a ghost point) of each box.
    pub origins: Vec<[f64; 3]>,
    /// Where each point's values came from, axes (box, x, y, z).
    pub sources: Array4<u8>,
}

impl LevelBoxes {
    /// The [`Source`] of point `(x, y, z)` of box `b`.
    ///
    /// # Panics
    /// If the point is out of range.
    #[must_use]
    pub fn source(&self, b: usize, p: [usize; 3]) -> Source {
        match self.sources[(b, p[0], p[1], p[2])] {
            0 => Source::Level,
            1 => Source::Coarse,
            _ => Source::Flat,
        }
    }

    /// Number of points of each [`Source`] (level, coarse, flat) over all boxes.
    #[must_use]
    pub fn source_counts(&self) -> [usize; 3] {
        let mut c = [0; 3];
        for &s in &self.sources {
            c[usize::from(s.min(2))] += 1;
        }
        c
    }

    /// For each box, whether a kernel with `ghost` points per face (at most the boxes' own)
    /// read only level or coarse-filled data at each interior point, axes (box, x, y, z) over
    /// the interior of the boxes' ghost width: the cube of `2·ghost + 1` points around the
    /// point has no [`Source::Flat`] point.
    #[must_use]
    pub fn valid_interior(&self, ghost: usize) -> Array4<bool> {
        let n = self.boxes.n();
        let g = self.ghost;
        let ni = n - 2 * g;
        let k = ghost.min(g);
        let mut out = Array4::from_elem((self.tiles.len(), ni, ni, ni), true);
        out.axis_iter_mut(Axis(0))
            .into_par_iter()
            .enumerate()
            .for_each(|(b, mut valid)| {
                let flat = self.sources.index_axis(Axis(0), b).mapv(|s| s == 2);
                // Separable dilation of the flat points by k along each axis.
                let dil = dilate(&dilate(&dilate(&flat, 0, k), 1, k), 2, k);
                valid.assign(&dil.slice(s![g..g + ni, g..g + ni, g..g + ni]).mapv(|d| !d));
            });
        out
    }
}

/// `a` or'ed with its neighbours within `k` along `axis`: for each shift, one pass over
/// shifted slices (not a lookup of `2k + 1` neighbours per point).
fn dilate(a: &Array3<bool>, axis: usize, k: usize) -> Array3<bool> {
    let (ax, n) = (Axis(axis), a.shape()[axis]);
    let mut out = a.clone();
    for s in 1..=k.min(n.saturating_sub(1)) {
        out.slice_axis_mut(ax, Slice::from(..n - s))
            .zip_mut_with(&a.slice_axis(ax, Slice::from(s..)), |o, &v| *o |= v);
        out.slice_axis_mut(ax, Slice::from(s..))
            .zip_mut_with(&a.slice_axis(ax, Slice::from(..n - s)), |o, &v| *o |= v);
    }
    out
}

/// A lookup of a level's values by index: for each point of the patches' bounding box, the
/// patch that holds it (the first in file order).
struct LevelIndex<'a> {
    level: &'a Level,
    bound: IndexBox,
    owner: Array3<u32>,
}

impl<'a> LevelIndex<'a> {
    fn new(level: &'a Level) -> Option<Self> {
        let first = level.patches.first()?.bx;
        let bound = level.patches.iter().fold(first, |b, p| IndexBox {
            lo: std::array::from_fn(|d| b.lo[d].min(p.bx.lo[d])),
            hi: std::array::from_fn(|d| b.hi[d].max(p.bx.hi[d])),
        });
        let [a, b, c] = bound.shape();
        let mut owner = Array3::from_elem((a, b, c), u32::MAX);
        for (i, p) in level.patches.iter().enumerate().rev() {
            let o: [usize; 3] = std::array::from_fn(|d| (p.bx.lo[d] - bound.lo[d]) as usize);
            let [x, y, z] = p.bx.shape();
            owner
                .slice_mut(s![o[0]..o[0] + x, o[1]..o[1] + y, o[2]..o[2] + z])
                .fill(i as u32);
        }
        Some(LevelIndex {
            level,
            bound,
            owner,
        })
    }

    /// How many points from `p` along +z (at most `max`, at least 1) the patch holding `p`
    /// holds in a row (`p` must be held).
    fn run_z(&self, p: [i64; 3], max: usize) -> usize {
        let q: [usize; 3] = std::array::from_fn(|d| (p[d] - self.bound.lo[d]) as usize);
        let owner = self.owner[q];
        let row = self.owner.slice(s![q[0], q[1], q[2]..]);
        row.iter()
            .take(max)
            .take_while(|&&o| o == owner)
            .count()
            .max(1)
    }

    /// The patch and its local index holding level index `p`.
    fn find(&self, p: [i64; 3]) -> Option<(&'a Patch, [usize; 3])> {
        if !self.bound.contains(p) {
            return None;
        }
        let q: [usize; 3] = std::array::from_fn(|d| (p[d] - self.bound.lo[d]) as usize);
        let i = self.owner[q];
        let patch = self.level.patches.get(i as usize)?;
        Some((
            patch,
            std::array::from_fn(|d| (p[d] - patch.bx.lo[d]) as usize),
        ))
    }
}

/// The starts of tiles of `n` points covering `lo..=hi`: `lo, lo + n, ...`, the last moved
/// back to end at `hi` (or `lo` alone if the extent is below `n`).
fn tile_starts(lo: i64, hi: i64, n: i64) -> Vec<i64> {
    let mut starts = Vec::new();
    let mut s = lo;
    loop {
        if s + n > hi {
            starts.push((hi - n + 1).max(lo));
            return starts;
        }
        starts.push(s);
        s += n;
    }
}

/// The flat-state value of a variable: 1 for `chi`, `h11`, `h22`, `h33`, `lapse`, else 0.
fn flat_value(var: &str) -> f64 {
    match var {
        "chi" | "h11" | "h22" | "h33" | "lapse" => 1.0,
        _ => 0.0,
    }
}

/// Cuts level `level` of `h` into boxes of `interior³` interior points with `ghost` points
/// per face (see the [module documentation](self)).
///
/// # Errors
/// [`GrError::InvalidParameter`] if the level does not exist, has no patches, or
/// `interior` is 0; the errors of [`Hierarchy::check`].
pub fn cut(
    h: &Hierarchy,
    level: usize,
    interior: usize,
    ghost: usize,
    fill: Fill,
    vars: Option<&[&str]>,
) -> Result<LevelBoxes> {
    let lev = level_of(h, level)?;
    if interior == 0 {
        return Err(GrError::InvalidParameter {
            name: "box size".into(),
            why: "boxes need at least one interior point".into(),
        });
    }
    let (ni, g) = (interior as i64, ghost as i64);
    let mut tiles = Vec::new();
    let mut patch_of = Vec::new();
    for (pi, p) in lev.patches.iter().enumerate() {
        for &x in &tile_starts(p.bx.lo[0], p.bx.hi[0], ni) {
            for &y in &tile_starts(p.bx.lo[1], p.bx.hi[1], ni) {
                for &z in &tile_starts(p.bx.lo[2], p.bx.hi[2], ni) {
                    tiles.push(IndexBox {
                        lo: [x, y, z],
                        hi: [x + ni - 1, y + ni - 1, z + ni - 1],
                    });
                    patch_of.push(pi);
                }
            }
        }
    }
    let full: Vec<IndexBox> = tiles.iter().map(|t| t.grow(g)).collect();
    let Extracted {
        boxes,
        origins,
        sources,
    } = extract(h, level, &full, fill, vars)?;
    Ok(LevelBoxes {
        boxes,
        tiles,
        patch_of,
        ghost,
        dx: lev.dx,
        origins,
        sources,
    })
}

/// Cubic boxes of a level's data at given index boxes ([`extract`]).
#[derive(Clone, Debug)]
pub struct Extracted {
    /// The values, the hierarchy's variables, one box per index box.
    pub boxes: Boxes,
    /// The physical position of point (0, 0, 0) of each box.
    pub origins: Vec<[f64; 3]>,
    /// Where each point's values came from ([`Source`] as 0, 1, 2), axes (box, x, y, z).
    pub sources: Array4<u8>,
}

impl Extracted {
    /// Whether every point of box `b` came from the level itself ([`Source::Level`]).
    #[must_use]
    pub fn all_from_level(&self, b: usize) -> bool {
        self.sources.index_axis(Axis(0), b).iter().all(|&s| s == 0)
    }
}

/// The level `level` of `h` at each of `boxes` (cubes of one size, any position on the
/// level's index space), points outside the level's patches filled as `fill` says; the
/// variables `vars` in that order, or all of them.
///
/// # Errors
/// [`GrError::InvalidParameter`] if the level does not exist or has no patches, or the boxes
/// are not cubes of one size; [`GrError::MissingField`] for a variable the hierarchy lacks;
/// the errors of [`Hierarchy::check`].
pub fn extract(
    h: &Hierarchy,
    level: usize,
    boxes: &[IndexBox],
    fill: Fill,
    vars: Option<&[&str]>,
) -> Result<Extracted> {
    let lev = level_of(h, level)?;
    // The variables copied, as indices of the hierarchy's.
    let picked: Vec<usize> = match vars {
        None => (0..h.vars.len()).collect(),
        Some(names) => var_indices(&h.vars, names, &format!("boxes of level {level}"))?,
    };
    let index = LevelIndex::new(lev).ok_or_else(|| GrError::InvalidParameter {
        name: format!("level {level}"),
        why: "it has no patches".into(),
    })?;
    let n = boxes.first().map_or(0, |b| b.shape()[0]);
    if let Some(b) = boxes.iter().find(|b| b.shape() != [n; 3]) {
        return Err(GrError::InvalidParameter {
            name: "boxes to extract".into(),
            why: format!("{b} is not a cube of {n}^3 points like the first"),
        });
    }
    let coarse = match (fill, level) {
        (Fill::Coarse, l) if l > 0 => {
            let ratio = h.ref_ratios[l - 1] as i64;
            LevelIndex::new(&h.levels[l - 1]).map(|c| (c, ratio))
        }
        _ => None,
    };
    let nv = picked.len();
    let flat: Vec<f64> = picked.iter().map(|&v| flat_value(&h.vars[v])).collect();
    let mut data = Array5::<f64>::zeros((boxes.len(), nv, n, n, n));
    let mut sources = Array4::<u8>::zeros((boxes.len(), n, n, n));
    data.axis_iter_mut(Axis(0))
        .into_par_iter()
        .zip(sources.axis_iter_mut(Axis(0)))
        .zip(boxes)
        .for_each(|((mut bx, mut src), full)| {
            for a in 0..n {
                for b in 0..n {
                    let mut c = 0;
                    while c < n {
                        let p = [
                            full.lo[0] + a as i64,
                            full.lo[1] + b as i64,
                            full.lo[2] + c as i64,
                        ];
                        if let Some((patch, q)) = index.find(p) {
                            // The run along z that this patch holds: one contiguous copy per
                            // variable (both arrays in standard layout, z fastest).
                            let len = index.run_z(p, n - c);
                            let [_, px, py, pz] = [0, 1, 2, 3].map(|d| patch.data.shape()[d]);
                            match (bx.as_slice_mut(), patch.data.as_slice()) {
                                (Some(dst), Some(from)) => {
                                    for (v, &w) in picked.iter().enumerate() {
                                        let o = ((v * n + a) * n + b) * n + c;
                                        let i = ((w * px + q[0]) * py + q[1]) * pz + q[2];
                                        dst[o..o + len].copy_from_slice(&from[i..i + len]);
                                    }
                                }
                                _ => {
                                    for (v, &w) in picked.iter().enumerate() {
                                        bx.slice_mut(s![v, a, b, c..c + len]).assign(
                                            &patch.data.slice(s![w, q[0], q[1], q[2]..q[2] + len]),
                                        );
                                    }
                                }
                            }
                            src.slice_mut(s![a, b, c..c + len]).fill(0);
                            c += len;
                            continue;
                        }
                        if let Some(vals) = coarse
                            .as_ref()
                            .and_then(|(ci, r)| interpolate_coarse(ci, *r, h.centering, p, &picked))
                        {
                            for (v, val) in vals.into_iter().enumerate() {
                                bx[(v, a, b, c)] = val;
                            }
                            src[(a, b, c)] = 1;
                            c += 1;
                            continue;
                        }
                        // No data: the flat state, for the run of points no patch holds.
                        let mut len = 1;
                        while c + len < n && coarse.is_none() && {
                            let q = [p[0], p[1], p[2] + len as i64];
                            index.find(q).is_none()
                        } {
                            len += 1;
                        }
                        for (v, val) in flat.iter().enumerate() {
                            bx.slice_mut(s![v, a, b, c..c + len]).fill(*val);
                        }
                        src.slice_mut(s![a, b, c..c + len]).fill(2);
                        c += len;
                    }
                }
            }
        });
    let o = h.centering.offset();
    let origins = boxes
        .iter()
        .map(|b| std::array::from_fn(|d| h.prob_lo[d] + (b.lo[d] as f64 + o) * lev.dx))
        .collect();
    Ok(Extracted {
        boxes: Boxes::new(data, picked.iter().map(|&v| h.vars[v].clone()).collect())?,
        origins,
        sources,
    })
}

/// Level `level` of `h`, after checking the hierarchy.
fn level_of(h: &Hierarchy, level: usize) -> Result<&Level> {
    h.check()?;
    h.levels
        .get(level)
        .ok_or_else(|| GrError::InvalidParameter {
            name: "level".into(),
            why: format!(
                "{level} does not exist (the data has {} levels)",
                h.levels.len()
            ),
        })
}

/// 1-D cubic Lagrange weights on the points −1, 0, 1, 2 at `t ∈ [0, 1)`.
fn lagrange4(t: f64) -> [f64; 4] {
    [
        -t * (t - 1.0) * (t - 2.0) / 6.0,
        (t + 1.0) * (t - 1.0) * (t - 2.0) / 2.0,
        -(t + 1.0) * t * (t - 2.0) / 2.0,
        (t + 1.0) * t * (t - 1.0) / 6.0,
    ]
}

/// The fine point `p` (refinement `r` over the coarse level) interpolated from the coarse
/// level, every variable; `None` unless the coarse level holds all 4³ points around it.
fn interpolate_coarse(
    coarse: &LevelIndex<'_>,
    r: i64,
    centering: Centering,
    p: [i64; 3],
    vars: &[usize],
) -> Option<Vec<f64>> {
    let mut base = [0_i64; 3];
    let mut w = [[0.0; 4]; 3];
    for d in 0..3 {
        // The coarse index coordinate of the fine point.
        let c = match centering {
            Centering::Cell => (p[d] as f64 + 0.5) / r as f64 - 0.5,
            Centering::Vertex => p[d] as f64 / r as f64,
        };
        let f = c.floor();
        base[d] = f as i64;
        w[d] = lagrange4(c - f);
    }
    let mut out = vec![0.0; vars.len()];
    for a in 0..4 {
        for b in 0..4 {
            for c in 0..4 {
                let q = [base[0] - 1 + a, base[1] - 1 + b, base[2] - 1 + c];
                let (patch, l) = coarse.find(q)?;
                let wt = w[0][a as usize] * w[1][b as usize] * w[2][c as usize];
                for (o, &v) in out.iter_mut().zip(vars) {
                    *o += wt * patch.data[(v, l[0], l[1], l[2])];
                }
            }
        }
    }
    Some(out)
}

/// Puts per-box results on the interior (axes (box, variable, x, y, z) with the tiles'
/// `interior³` points, e.g. a kernel's output) onto patches shaped as the level's, with
/// the variables `vars`: every point of a patch takes the value of a tile of that patch
/// that covers it. Points where `valid` (as [`LevelBoxes::valid_interior`]) is false become
/// NaN.
///
/// # Errors
/// [`GrError::Shape`] if `values` or `valid` do not match the tiles.
pub fn paste(
    lb: &LevelBoxes,
    level: &Level,
    values: ArrayView5<f64>,
    valid: &Array4<bool>,
) -> Result<Vec<Patch>> {
    let ni = lb.tiles.first().map_or(0, |t| t.shape()[0]);
    let nv = values.shape()[1];
    let want = [lb.tiles.len(), nv, ni, ni, ni];
    if values.shape() != want || valid.shape() != [want[0], ni, ni, ni] {
        return Err(GrError::Shape {
            what: "results per tile (box, variable, x, y, z) and their validity".into(),
            expected: format!("{want:?} and {:?}", [want[0], ni, ni, ni]),
            got: format!("{:?} and {:?}", values.shape(), valid.shape()),
        });
    }
    let mut patches: Vec<Patch> = level
        .patches
        .iter()
        .map(|p| Patch::zeros(p.bx, nv))
        .collect();
    for (t, (tile, &pi)) in lb.tiles.iter().zip(&lb.patch_of).enumerate() {
        let patch = &mut patches[pi];
        let Some(common) = tile.intersect(&patch.bx) else {
            continue;
        };
        let [sx, sy, sz] = common.shape();
        let at = |b: &IndexBox| -> [usize; 3] {
            std::array::from_fn(|d| (common.lo[d] - b.lo[d]) as usize)
        };
        let (pt, pp) = (at(tile), at(&patch.bx));
        for v in 0..nv {
            for i in 0..sx {
                for j in 0..sy {
                    for k in 0..sz {
                        let (a, b, c) = (pt[0] + i, pt[1] + j, pt[2] + k);
                        let val = if valid[(t, a, b, c)] {
                            values[(t, v, a, b, c)]
                        } else {
                            f64::NAN
                        };
                        patch.data[(v, pp[0] + i, pp[1] + j, pp[2] + k)] = val;
                    }
                }
            }
        }
    }
    Ok(patches)
}

/// How [`restrict`] computes a coarse value from the fine ones.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Restriction {
    /// The mean of the `r³` fine cells of a coarse cell (AMReX's `average_down`): exact for
    /// cell averages, 2nd-order accurate as point values (the mean of the fine centres is
    /// u + (r² − 1)·dx_f²/24·∇²u + …). For vertex data: injection.
    #[default]
    Average,
    /// 4th-order point values: the tensor-product cubic Lagrange interpolation of the fine
    /// values at the coarse point (for cells at factor 2 the weights (−1, 9, 9, −1)/16 per
    /// axis on the fine cells around it). For vertex data: injection.
    Lagrange4,
}

/// Level `fine` of `h` restricted onto its coarser index space by refinement ratio
/// `ratio`: one patch per fine patch, over the coarse points the patch covers (cells: its box
/// coarsened, which must be aligned to `ratio`; vertices: the fine points at multiples of
/// `ratio`). The result's `dx` is `ratio` times the fine one. [`Restriction::Lagrange4`]
/// reads one fine cell beyond the coarse cell on each side, from any patch of the level; a
/// coarse value whose fine points no patch holds is NaN.
///
/// # Errors
/// [`GrError::InvalidParameter`] if the level does not exist, `ratio < 2`, a cell patch is
/// not aligned to `ratio`, or [`Restriction::Lagrange4`] of cells has a ratio other than 2.
pub fn restrict(h: &Hierarchy, fine: usize, ratio: usize, how: Restriction) -> Result<Level> {
    let lev = h
        .levels
        .get(fine)
        .ok_or_else(|| GrError::InvalidParameter {
            name: "level".into(),
            why: format!(
                "{fine} does not exist (the data has {} levels)",
                h.levels.len()
            ),
        })?;
    if ratio < 2 {
        return Err(GrError::InvalidParameter {
            name: "restriction ratio".into(),
            why: format!("{ratio}: must be at least 2"),
        });
    }
    let r = ratio as i64;
    if h.centering == Centering::Cell && how == Restriction::Lagrange4 && ratio != 2 {
        return Err(GrError::InvalidParameter {
            name: format!("restriction of level {fine} by {ratio}"),
            why: "the 4th-order restriction of cells needs ratio 2".into(),
        });
    }
    let index = LevelIndex::new(lev);
    let nv = h.vars.len();
    // The fine value of variable `v` at `q`, from any patch of the level (NaN if none).
    let fine_value = |v: usize, q: [i64; 3]| -> f64 {
        index
            .as_ref()
            .and_then(|ix| ix.find(q))
            .map_or(f64::NAN, |(pp, l)| pp.data[(v, l[0], l[1], l[2])])
    };
    // The coarse value of variable `v` at coarse index `c`.
    let coarse_value = |v: usize, c: [i64; 3]| -> f64 {
        match (h.centering, how) {
            (Centering::Vertex, _) => fine_value(v, c.map(|x| x * r)),
            (Centering::Cell, Restriction::Average) => {
                let f0 = c.map(|x| x * r);
                let mut sum = 0.0;
                for a in 0..r {
                    for b in 0..r {
                        for cc in 0..r {
                            sum += fine_value(v, [f0[0] + a, f0[1] + b, f0[2] + cc]);
                        }
                    }
                }
                sum / (r * r * r) as f64
            }
            (Centering::Cell, Restriction::Lagrange4) => {
                let w = [-1.0 / 16.0, 9.0 / 16.0, 9.0 / 16.0, -1.0 / 16.0];
                let f0 = c.map(|x| x * 2 - 1);
                let mut sum = 0.0;
                for a in 0..4 {
                    for b in 0..4 {
                        for cc in 0..4 {
                            let q = [f0[0] + a, f0[1] + b, f0[2] + cc];
                            sum +=
                                w[a as usize] * w[b as usize] * w[cc as usize] * fine_value(v, q);
                        }
                    }
                }
                sum
            }
        }
    };
    let mut patches = Vec::with_capacity(lev.patches.len());
    for (pi, p) in lev.patches.iter().enumerate() {
        let cbx = match h.centering {
            Centering::Cell => {
                let c = p.bx.coarsen(r);
                if c.refine(r) != p.bx {
                    return Err(GrError::InvalidParameter {
                        name: format!("restriction of level {fine} by {ratio}"),
                        why: format!("patch {pi} {} is not aligned to {ratio}", p.bx),
                    });
                }
                c
            }
            // The coarse vertices among the patch's points.
            Centering::Vertex => IndexBox {
                lo: p
                    .bx
                    .lo
                    .map(|l| l.div_euclid(r) + i64::from(l.rem_euclid(r) != 0)),
                hi: p.bx.hi.map(|x| x.div_euclid(r)),
            },
        };
        if (0..3).any(|d| cbx.hi[d] < cbx.lo[d]) {
            continue;
        }
        let [cx, cy, cz] = cbx.shape();
        let data = Array4::from_shape_fn((nv, cx, cy, cz), |(v, i, j, k)| {
            coarse_value(
                v,
                [
                    cbx.lo[0] + i as i64,
                    cbx.lo[1] + j as i64,
                    cbx.lo[2] + k as i64,
                ],
            )
        });
        patches.push(Patch { bx: cbx, data });
    }
    let domain = match h.centering {
        Centering::Cell => lev.domain.coarsen(r),
        Centering::Vertex => IndexBox {
            lo: lev.domain.lo.map(|l| l.div_euclid(r)),
            hi: lev.domain.hi.map(|x| x.div_euclid(r)),
        },
    };
    Ok(Level {
        dx: lev.dx * ratio as f64,
        domain,
        step: lev.step,
        patches,
    })
}

/// A level interpolated onto a grid `F` times finer ([`refine_level`]).
#[derive(Clone, Debug)]
pub struct Refined {
    /// The fine level: spacing dx/F, the domain and every patch refined by F, the values at
    /// the fine points; NaN where the interpolation's stencil left the level's data.
    pub level: Level,
    /// Fine points without a value.
    pub nan_points: usize,
    /// Boxes of `box_size³` coarse points the level was cut into.
    pub boxes: usize,
}

/// Level `level` of `h` interpolated with `interp` onto a grid `interp.factor()` times finer:
/// each patch is covered by boxes of `box_size` coarse points whose interpolated outputs
/// ([`Interp::output_len`] points per axis) tile the refined patch. Cell-centred data need
/// `align_corners = false` (fine cell `i` at coarse index coordinate `(i + ½)/F − ½`: a box
/// whose first point is coarse index `c0` gives the fine cells from `F·c0 + 5F/2`), vertex
/// data `align_corners = true` (fine point `i` at `i/F`: from `F·c0 + 2F`). A fine point
/// whose interpolation reads a coarse point no patch holds is NaN.
///
/// # Errors
/// [`GrError::InvalidParameter`] for a level that does not exist, an alignment that does not
/// match the centring, or an odd factor for cells; the errors of [`Interp::output_len`].
pub fn refine_level(
    h: &Hierarchy,
    level: usize,
    interp: &Interp,
    box_size: usize,
) -> Result<Refined> {
    let lev = level_of(h, level)?;
    let f = interp.factor() as i64;
    interp.output_len(box_size)?;
    let (back, offset) = match (h.centering, interp.align_corners()) {
        (Centering::Cell, false) if f % 2 == 0 => (3, 5 * f / 2),
        (Centering::Vertex, true) => (2, 2 * f),
        _ => {
            return Err(GrError::InvalidParameter {
                name: "interpolation".into(),
                why: format!(
                    "{:?}-centred data need align_corners = {} (and an even factor for cells)",
                    h.centering,
                    h.centering == Centering::Vertex
                ),
            })
        }
    };
    let n = box_size as i64;
    let step = n - SPAN_OF_INTERP;
    // Per patch: the boxes' first coarse points, the fine patch box.
    let fine_box = |b: &IndexBox| match h.centering {
        Centering::Cell => b.refine(f),
        Centering::Vertex => IndexBox {
            lo: b.lo.map(|l| l * f),
            hi: b.hi.map(|x| x * f),
        },
    };
    let mut boxes = Vec::new();
    let mut owner = Vec::new();
    for (pi, p) in lev.patches.iter().enumerate() {
        let fb = fine_box(&p.bx);
        let starts = |d: usize| -> Vec<i64> {
            let mut v = Vec::new();
            let mut c0 = p.bx.lo[d] - back;
            while f * c0 + offset <= fb.hi[d] {
                v.push(c0);
                c0 += step;
            }
            v
        };
        for &x in &starts(0) {
            for &y in &starts(1) {
                for &z in &starts(2) {
                    boxes.push(IndexBox {
                        lo: [x, y, z],
                        hi: [x + n - 1, y + n - 1, z + n - 1],
                    });
                    owner.push(pi);
                }
            }
        }
    }
    let ex = extract(h, level, &boxes, Fill::Flat, None)?;
    let fine = interp.apply(&ex.boxes)?;
    let nv = h.vars.len();
    let mut patches: Vec<Patch> = lev
        .patches
        .iter()
        .map(|p| Patch::zeros(fine_box(&p.bx), nv))
        .collect();
    for p in &mut patches {
        p.data.fill(f64::NAN);
    }
    let k = SPAN_OF_INTERP as usize + 1;
    let nb = box_size - k + 1;
    for (b, (cb, &pi)) in boxes.iter().zip(&owner).enumerate() {
        // Base positions o whose k³ input points all came from the level.
        let level_pts = ex.sources.index_axis(Axis(0), b).mapv(|s| s == 0);
        let ok = window_all(&window_all(&window_all(&level_pts, 0, k), 1, k), 2, k);
        let patch = &mut patches[pi];
        let i0: [i64; 3] = std::array::from_fn(|d| f * cb.lo[d] + offset);
        for ((v, mx, my, mz), &val) in fine.data.slice(s![b, .., .., .., ..]).indexed_iter() {
            let m = [mx, my, mz];
            let cell: [i64; 3] = std::array::from_fn(|d| i0[d] + m[d] as i64);
            if !patch.bx.contains(cell) {
                continue;
            }
            let o = m.map(|x| (x / f as usize).min(nb - 1));
            if ok[o] {
                let q: [usize; 3] = std::array::from_fn(|d| (cell[d] - patch.bx.lo[d]) as usize);
                patch.data[(v, q[0], q[1], q[2])] = val;
            }
        }
    }
    let nan_points = patches
        .iter()
        .map(|p| p.data.iter().filter(|x| x.is_nan()).count())
        .sum::<usize>()
        / nv.max(1);
    Ok(Refined {
        level: Level {
            dx: lev.dx / f as f64,
            domain: fine_box(&lev.domain),
            step: lev.step,
            patches,
        },
        nan_points,
        boxes: boxes.len(),
    })
}

/// Input points per axis beyond a base position that an interpolation stencil reads (the
/// 6-point least-squares stencil `o..=o+5`; 4-point Lagrange reads a subset).
const SPAN_OF_INTERP: i64 = 5;

/// For each start `o` along `axis` with `o + k ≤ len`, whether `a` is true at all of
/// `o..o+k` (the other axes unchanged); the result is `len − k + 1` long on `axis`.
fn window_all(a: &Array3<bool>, axis: usize, k: usize) -> Array3<bool> {
    let mut shape = [a.shape()[0], a.shape()[1], a.shape()[2]];
    shape[axis] = shape[axis] + 1 - k;
    Array3::from_shape_fn(shape, |(x, y, z)| {
        (0..k).all(|t| {
            let mut q = [x, y, z];
            q[axis] += t;
            a[q]
        })
    })
}

#[cfg(test)]
mod tests {
    use ndarray::Array3;

    use super::dilate;

    /// The dilation by shifted slices against the definition: a point is set where a point
    /// within `k` along the axis is (inside the array).
    #[test]
    fn dilation_matches_its_definition() {
        let mut rng = crate::rng::SplitMix64(3);
        let a = Array3::from_shape_simple_fn((7, 5, 9), || rng.uniform(0.0, 1.0) < 0.1);
        for axis in 0..3 {
            for k in 0..5 {
                let n = a.shape()[axis] as i64;
                let want = Array3::from_shape_fn(a.raw_dim(), |(x, y, z)| {
                    let p = [x, y, z];
                    (p[axis] as i64 - k as i64..=p[axis] as i64 + k as i64)
                        .filter(|i| (0..n).contains(i))
                        .any(|i| {
                            let mut q = p;
                            q[axis] = i as usize;
                            a[q]
                        })
                });
                assert_eq!(dilate(&a, axis, k), want, "axis {axis}, k {k}");
            }
        }
    }
}
