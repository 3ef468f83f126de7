//! Data from simulation output: coarse boxes and their truth cut from a level of an AMReX
//! plotfile or a Chombo HDF5 file (`data.source = "plotfile"` or `"hdf5"`).
//!
//! Level `L` of the file (`data.level`) is the truth. The coarse data are that level restricted
//! by averaging its 2×2×2 cells (`data.coarse = "restrict"`, AMReX's `average_down`,
//! [`tiles::restrict`]) or the file's own level `L − 1` (`"level"`, which must be refined by
//! the model's factor). Both are cell-centred: index `i` of a level lies at
//! `prob_lo + (i + ½)·dx`.
//!
//! **Boxes.** Coarse boxes of `N = data.region.box_size` cells are placed on a lattice of
//! stride `data.stride` (default `N − 5`, so that the truth boxes of neighbouring coarse boxes
//! abut), the last one on each axis moved back to the end of the range, over the positions
//! where the truth box lies inside the fine level's bounding box. A box is kept if every one
//! of its cells comes from the coarse data ([`Extracted::all_from_level`]) and every cell of
//! its truth box from the fine level, and then left out if `χ < data.excise_chi` at any of
//! them (the punctures, which NR codes excise). [`BoxCounts`] says how many of each.
//!
//! **Index map.** [`Interp`] places output point `m` of a box whose first point has coarse
//! index `c0` at coarse index coordinate `c0 + 2 + (m + ½)/F` (`align_corners = false`). A
//! fine cell `f` of a level refined by `F` has its centre at coarse index coordinate
//! `(f + ½)/F − ½`, so output `m` is fine cell `F·c0 + 2F + F/2 + m`: for `F = 2` the fine
//! cells `2·c0 + 5 ..= 2·c0 + 4 + 2(N − 5)` on each axis ([`fine_start`]). With
//! `align_corners = true` the output points fall between fine cells: such a model is refused.
//! The truth box is the fine level's values at those cells, bit for bit.
//!
//! **Reflective boundaries** (`data.reflect = ["z"]`): GRTeclyn's z-symmetric runs
//! (`lo_boundary = 2` on z) hold only `z > 0`, and the refined levels are thinner than a box.
//! Each listed axis's low domain face is then a mirror ([`reflect`]): cell `i` is mirrored to
//! `−1 − i`, every variable multiplied by its [`parity`], as the simulation fills its ghost
//! cells there.

use std::path::{Path, PathBuf};

use gr_core::amr::{Centering, Hierarchy, IndexBox, Level, Patch};
use gr_core::tiles::{self, Extracted, Fill, Restriction};
use gr_core::{Boxes, Interp};
use ndarray::{concatenate, Axis};
use serde::{Deserialize, Serialize};

use super::config::DataConfig;
use super::data::Sample;
use super::physics::Physics;
use super::train::select;
use super::{Result, SrError};
use crate::cli::files::{read_levels_file, Format};

/// Where the data of a run come from (`data.source`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Source {
    /// The spacetime of `data.scenario`, sampled exactly ([`super::data::generate`]).
    #[default]
    Analytic,
    /// AMReX plotfile folders (GRTeclyn's output).
    Plotfile,
    /// Chombo HDF5 files (GRChombo's output; the `hdf5` feature).
    Hdf5,
}

impl Source {
    /// Whether the data come from files.
    #[must_use]
    pub fn is_file(self) -> bool {
        self != Source::Analytic
    }
}

/// Where the coarse boxes come from (`data.coarse`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CoarseFrom {
    /// The fine level restricted by averaging (AMReX's `average_down`).
    #[default]
    Restrict,
    /// The file's next coarser level.
    Level,
}

/// A coordinate axis (`data.reflect`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Axis3 {
    /// x.
    X,
    /// y.
    Y,
    /// z.
    Z,
}

impl Axis3 {
    /// 0, 1 or 2.
    #[must_use]
    pub fn index(self) -> usize {
        self as usize
    }
}

/// How many boxes a level gave.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct BoxCounts {
    /// Lattice positions tried.
    pub candidates: usize,
    /// Positions left out because a cell of the coarse box or of its truth box is not in the
    /// data.
    pub outside: usize,
    /// Positions left out by the excision (`χ < data.excise_chi` somewhere).
    pub excised: usize,
    /// Boxes kept.
    pub kept: usize,
}

impl std::fmt::Display for BoxCounts {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} boxes kept of {} positions ({} not inside the data, {} excised)",
            self.kept, self.candidates, self.outside, self.excised
        )
    }
}

/// The boxes of one level of one file.
#[derive(Clone, Debug)]
pub struct LevelSample {
    /// The coarse boxes and the truth; the mass is the one given for the file.
    pub sample: Sample,
    /// The simulation time of the file.
    pub time: f64,
    /// The truth box of each coarse box, on the fine level's index space.
    pub fine_boxes: Vec<IndexBox>,
    /// How many boxes were tried, kept and left out.
    pub counts: BoxCounts,
}

/// A file ready to be cut: the variables of the loss, as read and mirrored across the
/// reflective faces ([`prepare`]).
#[derive(Clone, Debug)]
pub struct Prepared {
    /// The file.
    pub path: PathBuf,
    /// The variables of the loss, as in the file.
    pub file: Hierarchy,
    /// The same, mirrored.
    pub data: Hierarchy,
}

/// The parity of variable `var` under the reflection `x_axis → −x_axis`: −1 if the digits
/// that end its name (the tensor indices of `h12`, `Gamma3`, `shift1`, …, 1 = x) hold the
/// axis an odd number of times, else +1 (scalars: `chi`, `K`, `Theta`, `lapse`, `phi`, `Pi`).
#[must_use]
pub fn parity(var: &str, axis: usize) -> f64 {
    let digit = char::from(b'1' + axis as u8);
    let n = var
        .chars()
        .rev()
        .take_while(char::is_ascii_digit)
        .filter(|&c| c == digit)
        .count();
    if n % 2 == 1 {
        -1.0
    } else {
        1.0
    }
}

/// `h` with every level mirrored across the low face of each axis of `axes` (module docs):
/// each patch is joined by its mirror image (index `i → 2·lo − 1 − i`, `lo` the domain's low
/// index on that axis, values times [`parity`]), and the domain grows to hold it.
#[must_use]
pub fn reflect(h: &Hierarchy, axes: &[Axis3]) -> Hierarchy {
    let mut out = h.clone();
    for d in axes.iter().map(|a| a.index()) {
        let signs: Vec<f64> = out.vars.iter().map(|v| parity(v, d)).collect();
        for level in &mut out.levels {
            let lo = level.domain.lo[d];
            let mirror = |i: i64| 2 * lo - 1 - i;
            let mirrored: Vec<_> = level
                .patches
                .iter()
                .map(|p| {
                    let mut bx = p.bx;
                    (bx.lo[d], bx.hi[d]) = (mirror(p.bx.hi[d]), mirror(p.bx.lo[d]));
                    let mut data = p.data.clone();
                    data.invert_axis(Axis(d + 1));
                    for (mut v, s) in data.axis_iter_mut(Axis(0)).zip(&signs) {
                        v *= *s;
                    }
                    Patch { bx, data }
                })
                .collect();
            level.patches.extend(mirrored);
            level.domain.lo[d] = mirror(level.domain.hi[d]);
        }
    }
    out
}

/// The model's interpolation, which data from files need.
///
/// # Errors
/// [`SrError::Config`] without one (`model.factor = 1`).
pub fn need_interp(interp: Option<&Interp>) -> Result<&Interp> {
    interp.ok_or_else(|| SrError::Config("data from files need a model.factor of 2 or more".into()))
}

/// The fine cell of output point 0 of a box whose first point is coarse index 0, on each
/// axis (module docs): `F·(c + ½) − ½` for the output's coarse index coordinate `c` of cell
/// data, `F·c` of vertex data; `None` if that is not an integer, i.e. the interpolation's
/// points are not points of the fine level (`align_corners` does not match the centering).
#[must_use]
pub fn fine_start(interp: &Interp, centering: Centering) -> Option<i64> {
    let o = centering.offset();
    let f = interp.factor() as f64 * (interp.index_coordinate(0) + o) - o;
    (f.fract() == 0.0).then_some(f as i64)
}

/// The truth box of a coarse box whose first point is `c0`: the fine cells
/// `F·c0 + offset ..= F·c0 + offset + nf − 1` on each axis (`offset` from [`fine_start`],
/// `nf` the interpolation's output points per axis).
#[must_use]
pub fn fine_box(c0: [i64; 3], offset: i64, factor: usize, nf: usize) -> IndexBox {
    let lo = c0.map(|c| factor as i64 * c + offset);
    IndexBox {
        lo,
        hi: lo.map(|v| v + nf as i64 - 1),
    }
}

/// Reads the simulation output at `path` (its [`Source`]), checks that it has `data.level`
/// (and the level below for `coarse = "level"`) and the variables of `physics`, and mirrors
/// it across `data.reflect`.
///
/// # Errors
/// [`SrError::Read`] if the file cannot be read; [`SrError::Level`] naming the file and level
/// if the level does not exist or a variable is missing.
pub fn prepare(path: &Path, data: &DataConfig, physics: &Physics) -> Result<Prepared> {
    let format = match data.source {
        Source::Hdf5 => Format::Hdf5,
        Source::Plotfile => Format::Plotfile,
        Source::Analytic => Format::of_path(path),
    };
    let file = read_levels_file(path, format).map_err(|source| SrError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    let level_err = |why: String| SrError::Level {
        path: path.to_path_buf(),
        level: data.level,
        why,
    };
    let n = file.levels.len();
    if data.level >= n {
        return Err(level_err(format!(
            "the file has levels 0 to {} (data.level)",
            n.saturating_sub(1)
        )));
    }
    if data.coarse == CoarseFrom::Level && data.level == 0 {
        return Err(level_err(
            "data.coarse = \"level\" needs a coarser level below data.level".into(),
        ));
    }
    let selected = file
        .select(&physics.vars(), "the constraint loss")
        .map_err(|e| level_err(e.to_string()))?;
    Ok(Prepared {
        path: path.to_path_buf(),
        data: reflect(&selected, &data.reflect),
        file: selected,
    })
}

/// Cuts the coarse boxes and their truth from a [`Prepared`] file (module docs), for the
/// model's interpolation `interp`; boxes with `χ < excise_chi` somewhere are left out. The
/// sample's mass is `mass`.
///
/// # Errors
/// [`SrError::Level`] naming the file and level if the interpolation's points are not cells
/// of the fine level (`align_corners`), the coarse level is not refined by the model's
/// factor or the data have no `chi` for the excision; [`SrError::NoBoxes`] if no box is
/// kept; the errors of [`tiles::restrict`] and [`tiles::extract`].
pub fn cut(
    p: &Prepared,
    data: &DataConfig,
    interp: &Interp,
    excise_chi: Option<f64>,
    mass: f64,
) -> Result<LevelSample> {
    let h = &p.data;
    let (l, f) = (data.level, interp.factor());
    let level_err = |why: String| SrError::Level {
        path: p.path.clone(),
        level: l,
        why,
    };
    let Some(offset) = fine_start(interp, h.centering) else {
        return Err(level_err(format!(
            "the data are {:?}-centred and the model's interpolation (align_corners = {}) \
             puts its points between the fine level's: set model.align_corners = {}",
            h.centering,
            interp.align_corners(),
            !interp.align_corners()
        )));
    };
    let fine = &h.levels[l];
    let coarse = match data.coarse {
        CoarseFrom::Restrict => Hierarchy {
            vars: h.vars.clone(),
            ref_ratios: Vec::new(),
            levels: vec![tiles::restrict(h, l, f, Restriction::Average)?],
            ..h.clone_geometry()
        },
        CoarseFrom::Level => {
            if h.ref_ratios[l - 1] != f {
                return Err(level_err(format!(
                    "level {} is refined by {} but the model's factor is {f}",
                    l - 1,
                    h.ref_ratios[l - 1]
                )));
            }
            Hierarchy {
                vars: h.vars.clone(),
                ref_ratios: Vec::new(),
                levels: vec![h.levels[l - 1].clone()],
                ..h.clone_geometry()
            }
        }
    };
    let n = data.region.box_size;
    let nf = interp.output_len(n)?;
    let stride = data.stride.unwrap_or(n.saturating_sub(5)).max(1) as i64;
    let (cb, fb) = (bounds(&coarse.levels[0]), bounds(fine));
    let (Some(cb), Some(fb)) = (cb, fb) else {
        return Err(level_err("the level has no patches".into()));
    };
    let (ni, nfi, fi) = (n as i64, nf as i64, f as i64);
    // Per axis, the first points c0 of coarse boxes inside the coarse bounds whose truth box
    // (fine cells F·c0 + offset ..= F·c0 + offset + nf − 1) is inside the fine bounds.
    let per_axis: Vec<Vec<i64>> = (0..3)
        .map(|d| {
            let lo = cb.lo[d].max((fb.lo[d] - offset + fi - 1).div_euclid(fi));
            let hi = (cb.hi[d] - ni + 1).min((fb.hi[d] - nfi + 1 - offset).div_euclid(fi));
            lattice(lo, hi, stride)
        })
        .collect();
    let mut coarse_boxes = Vec::new();
    for &x in &per_axis[0] {
        for &y in &per_axis[1] {
            for &z in &per_axis[2] {
                coarse_boxes.push(IndexBox {
                    lo: [x, y, z],
                    hi: [x + ni - 1, y + ni - 1, z + ni - 1],
                });
            }
        }
    }
    let fine_boxes: Vec<IndexBox> = coarse_boxes
        .iter()
        .map(|c| fine_box(c.lo, offset, f, nf))
        .collect();
    let mut counts = BoxCounts {
        candidates: coarse_boxes.len(),
        ..BoxCounts::default()
    };
    let no_boxes = |why: String| SrError::NoBoxes {
        path: p.path.clone(),
        level: l,
        why,
    };
    if coarse_boxes.is_empty() {
        return Err(no_boxes(format!(
            "no box of {n}^3 coarse cells (data.region.box_size) fits in the data: the \
             coarse data span {cb}, the level {fb}"
        )));
    }
    let xc = tiles::extract(&coarse, 0, &coarse_boxes, Fill::Flat, None)?;
    let xf = tiles::extract(h, l, &fine_boxes, Fill::Flat, None)?;
    let chi = h.var_index("chi");
    let mut kept = Vec::new();
    for b in 0..coarse_boxes.len() {
        if !(xc.all_from_level(b) && xf.all_from_level(b)) {
            counts.outside += 1;
            continue;
        }
        if let Some(c) = excise_chi {
            let v = chi.ok_or_else(|| level_err("the excision needs the variable chi".into()))?;
            let below = |x: &Extracted| x.boxes.field(b, v).iter().any(|&a| a < c);
            if below(&xc) || below(&xf) {
                counts.excised += 1;
                continue;
            }
        }
        kept.push(b);
    }
    counts.kept = kept.len();
    if kept.is_empty() {
        return Err(no_boxes(format!(
            "no box of {n}^3 coarse cells is kept ({counts})"
        )));
    }
    Ok(LevelSample {
        sample: Sample {
            mass,
            coarse: select(&xc.boxes, &kept)?,
            truth: select(&xf.boxes, &kept)?,
            fine_dx: fine.dx,
        },
        time: h.time,
        fine_boxes: kept.iter().map(|&b| fine_boxes[b]).collect(),
        counts,
    })
}

/// The file of `p` with level `level` replaced by the values `y` of the truth boxes
/// `fine_boxes` (one box of `y` each, as [`cut`] gives them): levels `0 ..= level`, the
/// corrected one on the file's own patches, each cell from the first box that covers it and
/// NaN where none does (cells of the mirror images are dropped).
///
/// # Errors
/// [`SrError::Level`] if `y` does not have one box of the boxes' size per box.
pub fn corrected(
    p: &Prepared,
    level: usize,
    fine_boxes: &[IndexBox],
    y: &Boxes,
) -> Result<Hierarchy> {
    let nf = fine_boxes.first().map_or(0, |b| b.shape()[0]);
    if y.n_boxes() != fine_boxes.len() || (y.n_boxes() > 0 && y.n() != nf) {
        return Err(SrError::Level {
            path: p.path.clone(),
            level,
            why: format!(
                "{} corrected boxes of {}^3 for {} boxes of {nf}^3",
                y.n_boxes(),
                y.n(),
                fine_boxes.len()
            ),
        });
    }
    let src = &p.file.levels[level];
    let mut patches: Vec<Patch> = src
        .patches
        .iter()
        .map(|q| Patch {
            bx: q.bx,
            data: ndarray::Array4::from_elem(q.data.raw_dim(), f64::NAN),
        })
        .collect();
    for patch in &mut patches {
        for (b, fb) in fine_boxes.iter().enumerate() {
            let Some(common) = fb.intersect(&patch.bx) else {
                continue;
            };
            let [sx, sy, sz] = common.shape();
            let (o, q): ([usize; 3], [usize; 3]) = (
                std::array::from_fn(|d| (common.lo[d] - fb.lo[d]) as usize),
                std::array::from_fn(|d| (common.lo[d] - patch.bx.lo[d]) as usize),
            );
            let from = y.data.slice(ndarray::s![
                b,
                ..,
                o[0]..o[0] + sx,
                o[1]..o[1] + sy,
                o[2]..o[2] + sz
            ]);
            let mut to = patch.data.slice_mut(ndarray::s![
                ..,
                q[0]..q[0] + sx,
                q[1]..q[1] + sy,
                q[2]..q[2] + sz
            ]);
            ndarray::Zip::from(&mut to).and(&from).for_each(|t, &v| {
                if t.is_nan() {
                    *t = v;
                }
            });
        }
    }
    let mut levels: Vec<Level> = p.file.levels[..level].to_vec();
    levels.push(Level {
        patches,
        ..src.clone_geometry()
    });
    Ok(Hierarchy {
        vars: p.file.vars.clone(),
        ref_ratios: p.file.ref_ratios[..level].to_vec(),
        levels,
        ..p.file.clone_geometry()
    })
}

/// The training data of `data`'s files: the boxes of every file ([`prepare`], [`cut`] with
/// `data.excise_chi`), one after another, at mass `data.mass`, and the counts per file.
///
/// # Errors
/// As [`prepare`] and [`cut`]; [`SrError::Level`] if the files' levels have different
/// spacings.
pub fn training_sample(
    data: &DataConfig,
    interp: &Interp,
    physics: &Physics,
) -> Result<(Sample, Vec<(PathBuf, BoxCounts)>)> {
    let mut parts: Vec<LevelSample> = Vec::with_capacity(data.files.len());
    for path in &data.files {
        let s = cut(
            &prepare(path, data, physics)?,
            data,
            interp,
            data.excise_chi,
            data.mass,
        )?;
        if let Some(first) = parts.first() {
            if s.sample.fine_dx != first.sample.fine_dx {
                return Err(SrError::Level {
                    path: path.clone(),
                    level: data.level,
                    why: format!(
                        "dx = {} but the level of {} has dx = {}",
                        s.sample.fine_dx,
                        data.files[0].display(),
                        first.sample.fine_dx
                    ),
                });
            }
        }
        parts.push(s);
    }
    let join = |get: fn(&Sample) -> &Boxes| -> Result<Boxes> {
        let views: Vec<_> = parts.iter().map(|p| get(&p.sample).data.view()).collect();
        let data = concatenate(Axis(0), &views)
            .map_err(|e| SrError::Config(format!("joining the files' boxes: {e}")))?;
        Ok(Boxes::new(data, get(&parts[0].sample).vars.clone())?)
    };
    let sample = Sample {
        mass: data.mass,
        coarse: join(|s| &s.coarse)?,
        truth: join(|s| &s.truth)?,
        fine_dx: parts[0].sample.fine_dx,
    };
    let counts = data
        .files
        .iter()
        .cloned()
        .zip(parts.iter().map(|p| p.counts));
    Ok((sample, counts.collect()))
}

/// The bounding box of a level's patches (`None` without patches).
fn bounds(level: &Level) -> Option<IndexBox> {
    let first = level.patches.first()?.bx;
    Some(level.patches.iter().fold(first, |b, p| IndexBox {
        lo: std::array::from_fn(|d| b.lo[d].min(p.bx.lo[d])),
        hi: std::array::from_fn(|d| b.hi[d].max(p.bx.hi[d])),
    }))
}

/// `lo, lo + stride, …` up to `hi`, and `hi` itself (the last box moved back to the end of
/// the range); empty if `hi < lo`.
fn lattice(lo: i64, hi: i64, stride: i64) -> Vec<i64> {
    if hi < lo {
        return Vec::new();
    }
    let mut v: Vec<i64> = (lo..=hi).step_by(stride as usize).collect();
    if v.last() != Some(&hi) {
        v.push(hi);
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;
    use gr_core::interp::{Method, Weights};

    /// A level of `m³` cells at spacing `h` holding `u = sin(x + 2y − z) + 0.5 sin(2x + z)`
    /// at the cell centres (prob_lo 0).
    fn smooth(m: i64, h: f64) -> Hierarchy {
        let bx = IndexBox::new([0; 3], [m - 1; 3]).unwrap();
        let c = |i: usize| (i as f64 + 0.5) * h;
        let data = ndarray::Array4::from_shape_fn(
            (1, m as usize, m as usize, m as usize),
            |(_, i, j, k)| {
                let (x, y, z) = (c(i), c(j), c(k));
                (x + 2.0 * y - z).sin() + 0.5 * (2.0 * x + z).sin()
            },
        );
        Hierarchy {
            vars: vec!["u".into()],
            time: 0.0,
            prob_lo: [0.0; 3],
            prob_hi: [m as f64 * h; 3],
            centering: Centering::Cell,
            ref_ratios: Vec::new(),
            levels: vec![Level {
                dx: h,
                domain: bx,
                step: 0,
                patches: vec![Patch { bx, data }],
            }],
        }
    }

    /// max |interpolated restriction − fine cells| over the truth box of the coarse box at
    /// `c0 = 2` (16³), with the truth box shifted by `shift` fine cells.
    fn mapping_error(h: f64, how: Restriction, method: Method, shift: i64) -> f64 {
        let fine = smooth(40, h);
        let coarse = Hierarchy {
            levels: vec![tiles::restrict(&fine, 0, 2, how).unwrap()],
            ..fine.clone()
        };
        let interp = Interp::new(method, 2, false).unwrap();
        let n = 16;
        let cb = IndexBox::new([2; 3], [2 + n - 1; 3]).unwrap();
        let xc = tiles::extract(&coarse, 0, &[cb], Fill::Flat, None).unwrap();
        assert!(xc.all_from_level(0));
        let x = interp.apply(&xc.boxes).unwrap();
        let offset = fine_start(&interp, Centering::Cell).unwrap() + shift;
        let fb = fine_box(cb.lo, offset, 2, interp.output_len(n as usize).unwrap());
        let t = tiles::extract(&fine, 0, &[fb], Fill::Flat, None).unwrap();
        assert!(t.all_from_level(0));
        x.data
            .iter()
            .zip(&t.boxes.data)
            .fold(0.0, |m, (a, b)| f64::max(m, (a - b).abs()))
    }

    #[test]
    fn interpolated_restrictions_land_on_the_fine_cells() {
        let interp = Interp::new(Method::Lagrange4, 2, false).unwrap();
        assert_eq!(fine_start(&interp, Centering::Cell), Some(5));
        let b = fine_box([3, -4, 0], 5, 2, interp.output_len(16).unwrap());
        assert_eq!((b.lo, b.hi), ([11, -3, 5], [32, 18, 26]));
        // The vertex geometry is PyInterpX's align_corners = true; mixing them is refused.
        let corners = Interp::new(Method::Lagrange4, 2, true).unwrap();
        assert_eq!(fine_start(&corners, Centering::Vertex), Some(4));
        assert_eq!(fine_start(&corners, Centering::Cell), None);
        assert_eq!(fine_start(&interp, Centering::Vertex), None);
        let exact = Method::LeastSquares {
            weights: Weights::Exact,
        };
        // Halving dx: 4th-order errors with the 4th-order restriction, 2nd-order with the
        // average (cell averages read as point values), and 1st order one cell off.
        let order = |how, method, shift| {
            (mapping_error(0.04, how, method, shift) / mapping_error(0.02, how, method, shift))
                .log2()
        };
        for method in [Method::Lagrange4, exact] {
            let o = order(Restriction::Lagrange4, method, 0);
            assert!(
                (3.6..4.4).contains(&o),
                "{method:?}, Lagrange restriction: order {o}"
            );
            let o = order(Restriction::Average, method, 0);
            assert!((1.8..2.2).contains(&o), "{method:?}, average: order {o}");
            let o = order(Restriction::Lagrange4, method, 1);
            assert!(
                (0.8..1.2).contains(&o),
                "{method:?}, one cell off: order {o}"
            );
        }
        let lagrange = mapping_error(0.02, Restriction::Lagrange4, Method::Lagrange4, 0);
        let average = mapping_error(0.02, Restriction::Average, Method::Lagrange4, 0);
        assert!(lagrange < 0.01 * average, "{lagrange} vs {average}");
    }

    #[test]
    fn parities_follow_the_tensor_indices() {
        assert_eq!(parity("chi", 2), 1.0);
        assert_eq!(parity("h13", 2), -1.0);
        assert_eq!(parity("h33", 2), 1.0);
        assert_eq!(parity("A23", 1), -1.0);
        assert_eq!(parity("Gamma3", 2), -1.0);
        assert_eq!(parity("shift1", 2), 1.0);
        assert_eq!(parity("B1", 0), -1.0);
    }

    #[test]
    fn the_lattice_ends_at_the_range() {
        assert_eq!(lattice(0, 10, 4), [0, 4, 8, 10]);
        assert_eq!(lattice(3, 3, 4), [3]);
        assert_eq!(lattice(0, 8, 4), [0, 4, 8]);
        assert!(lattice(5, 4, 1).is_empty());
    }
}
