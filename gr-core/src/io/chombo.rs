//! Chombo HDF5 files: GRChombo's plot and checkpoint files, and the HDF5 plotfiles AMReX
//! writes in the same layout (`WriteMultiLevelPlotfileHDF5`).
//!
//! # The layout
//!
//! The root group has the attributes `num_components`, `component_0` … (the variable names),
//! `num_levels` and `time`, often also `iteration` and `max_level`; the group `Chombo_global`
//! has `SpaceDim` (3 here). Each level `l` is a group `level_l` with
//!
//! - attributes `dx`, `prob_domain` (a box: a compound of `lo_i`, `lo_j`, `lo_k`, `hi_i`,
//!   `hi_j`, `hi_k`), `ref_ratio` (from this level to the next), and optionally `dt`,
//!   `steps`, and on level 0 `prob_lo` and `prob_hi`;
//! - the dataset `boxes`: one box (the same compound) per patch;
//! - the dataset `data:offsets=0`: one 64-bit offset per box into the values, and one more
//!   (the total);
//! - the dataset `data:datatype=0`: the values, box after box; within a box all of component
//!   0, then all of component 1, …, each with x fastest, then y, then z;
//! - optionally the group `data_attributes` with the attributes `ghost` and `outputGhost`
//!   (compounds `intvecti`, `intvectj`, `intvectk`) and `comps`.
//!
//! GRChombo writes scalar attributes; AMReX writes 1-element arrays instead, adds attributes
//! of its own (`Vec_dx`, `ngrid`, `prob_lo`, …) and no `data_attributes`. The reader accepts
//! both and ignores attributes it does not use. Data are cell-centred ([`Centering::Cell`]):
//! cell `i` of a level lies at `prob_lo + (i + ½)·dx`, with `prob_lo` from level 0's
//! `prob_lo` (an array of 3 or a compound `x`, `y`, `z`) and 0 where the file gives none.
//!
//! # Ghosts and what else a file holds: [`Meta`]
//!
//! Chombo can store each box's data over the box grown by `outputGhost` cells on each side
//! (GRChombo's checkpoints do). The [`Patch`] model has no ghost field, so the reader keeps
//! every stored value: a patch's [`Patch::bx`] is the *grown* box, and its valid box (the
//! entry of `boxes`) is `bx` shrunk by the level's [`LevelMeta::output_ghost`]
//! ([`LevelMeta::valid_box`]). Ghost cells of neighbouring patches overlap each other's valid
//! cells; [`crate::Level::get`] returns the value of the first patch that holds a point, which
//! may be a ghost value, so look values up through the valid boxes where that matters.
//!
//! [`read()`] returns the [`Hierarchy`] together with a [`Meta`]: the facts of the file that
//! the hierarchy has no place for (ghost widths, `dt`, `iteration`, `max_level`, the finest
//! level's `ref_ratio`). [`write()`] takes both, so `write(read(f))` stores the same values,
//! boxes and metadata as `f`; for a hierarchy made in memory, [`Meta::new`] gives the plain
//! choice (no ghosts, no `dt`). This keeps the data model free of Chombo's details and makes
//! the ghost layout explicit at the one place it matters, instead of a flag on every patch.
//!
//! # Writing
//!
//! [`write()`] writes the GRChombo layout, all attributes scalars (the attribute reader of
//! Chombo itself reads every attribute into one value), integers as 32-bit, values as
//! float64, with `data_attributes` on every level. `prob_lo` is written (as a compound `x`,
//! `y`, `z`, Chombo's real vector) only where it is not 0, `prob_hi` only where it differs
//! from `prob_lo + (hi + 1)·dx` of level 0's domain, `steps` only where it is not 0. The file
//! appears atomically: it is written to a temporary file in the same folder, synced, then
//! renamed ([`crate::grtl::write_atomic_path`]).

use std::path::Path;

use h5::types::{FixedAscii, FixedUnicode, TypeDescriptor, VarLenAscii, VarLenUnicode};
use h5::{H5Type, Location};
use hdf5_metno as h5;
use ndarray::ArrayView4;

use crate::amr::{Centering, Hierarchy, IndexBox, Level, Patch};
use crate::error::{GrError, Result};
use crate::grtl::write_atomic_path;

/// The longest variable name, in bytes, the reader and writer handle.
pub const MAX_NAME_LEN: usize = 1024;

/// What a Chombo file records beyond the [`Hierarchy`]: enough for [`write()`] to reproduce a
/// file that [`read()`] returned.
#[derive(Clone, Debug, PartialEq)]
pub struct Meta {
    /// The root attribute `iteration` (the coarse step count), if the file has it.
    pub iteration: Option<i64>,
    /// The root attribute `max_level` (the finest level the run allows, which may exceed the
    /// levels present), if the file has it.
    pub max_level: Option<i64>,
    /// The finest level's `ref_ratio`, which refines nothing (GRChombo writes its run's
    /// ratio, AMReX writes 1); 1 where the file has none.
    pub finest_ref_ratio: usize,
    /// One entry per level, coarsest first.
    pub levels: Vec<LevelMeta>,
}

/// What a Chombo file records about one level beyond [`Level`].
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LevelMeta {
    /// The level's time step `dt`, if the file has it (GRChombo writes it, AMReX does not).
    pub dt: Option<f64>,
    /// `data_attributes/ghost`: the ghost cells the simulation held on each axis (0 where
    /// the file does not say).
    pub ghost: [i64; 3],
    /// `data_attributes/outputGhost`: the ghost cells stored on each axis, on both sides of
    /// each box (0 where the file does not say). The patches cover the boxes grown by it.
    pub output_ghost: [i64; 3],
}

impl Meta {
    /// The metadata for writing `h` without ghosts: no `dt`, `iteration` or `max_level`, and
    /// a finest `ref_ratio` of 1.
    #[must_use]
    pub fn new(h: &Hierarchy) -> Self {
        Meta {
            iteration: None,
            max_level: None,
            finest_ref_ratio: 1,
            levels: vec![LevelMeta::default(); h.levels.len()],
        }
    }
}

impl LevelMeta {
    /// The valid box of a patch of this level: its box without the stored ghost cells (the
    /// entry of the file's `boxes`).
    #[must_use]
    pub fn valid_box(&self, patch: &Patch) -> IndexBox {
        patch.bx.grow_by(self.output_ghost.map(|g| -g))
    }
}

/// Reads a Chombo HDF5 file: the hierarchy, cell-centred, with the patches over the boxes
/// grown by the stored ghost cells, and what else the file records (see the module
/// documentation).
///
/// # Errors
/// [`GrError::Io`] if the file cannot be opened; [`GrError::Hdf5`] naming the file, the
/// level and the attribute or dataset if the HDF5 library fails or the file does not follow
/// the layout: a missing attribute, group or dataset, a dimension other than 3, a box with
/// `hi < lo`, offsets that disagree with the boxes, components and ghosts, a repeated
/// variable name, ….
pub fn read(path: &Path) -> Result<(Hierarchy, Meta)> {
    read_inner(path, None)
}

/// [`read`] of the patches of level `level` (their boxes with the file's ghosts) that meet
/// one of the index boxes `cover` only, and of no patch of the other levels: the values of
/// the others are not read (their boxes and offsets are still checked). A rank's part of a
/// file whose whole would not fit one node.
///
/// # Errors
/// As [`read`].
pub fn read_covering(path: &Path, level: usize, cover: &[IndexBox]) -> Result<(Hierarchy, Meta)> {
    read_inner(path, Some((level, cover)))
}

/// [`read`], of the patches of the level that meet the boxes if given (none of the others).
fn read_inner(path: &Path, cover: Option<(usize, &[IndexBox])>) -> Result<(Hierarchy, Meta)> {
    // The HDF5 library's message for a missing file is long and unspecific.
    std::fs::metadata(path).map_err(|source| GrError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let at = At { path, level: None };
    let file = h5::File::open(path).ctx(at, "opening as HDF5")?;
    let root = Attrs::of(&file, at)?;
    let n_vars = root.count("num_components")?;
    let vars = (0..n_vars)
        .map(|i| root.string(&format!("component_{i}")))
        .collect::<Result<Vec<_>>>()?;
    let n_levels = root.count("num_levels")?;
    if n_levels == 0 {
        return Err(at.err("num_levels is 0"));
    }
    let time = root.get::<f64>("time")?;
    let iteration = root.opt::<i64>("iteration")?;
    let max_level = root.opt::<i64>("max_level")?;
    let global = group(&file, at, "Chombo_global")?;
    let dim = Attrs::of(&global, at)?.get::<i64>("SpaceDim")?;
    if dim != 3 {
        return Err(at.err(format!(
            "Chombo_global/SpaceDim is {dim}; only 3 dimensions are supported"
        )));
    }

    // No capacity from the file's counts: a corrupt `num_levels` must fail at its first
    // missing group, not in an allocation.
    let mut levels = Vec::new();
    let mut metas = Vec::new();
    let mut ref_ratios = Vec::new();
    let mut finest_ref_ratio = 1;
    let mut prob_lo = [0.0; 3];
    let mut prob_hi = [0.0; 3];
    for l in 0..n_levels {
        let at = at.at_level(l);
        let name = format!("level_{l}");
        if !file.link_exists(&name) {
            return Err(at.err(format!("missing group '{name}' (num_levels is {n_levels})")));
        }
        let g = file
            .group(&name)
            .ctx(at, &format!("opening group '{name}'"))?;
        let a = Attrs::of(&g, at)?;
        let dx = a.get::<f64>("dx")?;
        if !(dx.is_finite() && dx > 0.0) {
            return Err(at.err(format!("dx is {dx}, not a positive number")));
        }
        let domain = to_box(a.get::<H5Box>("prob_domain")?, at, "prob_domain")?;
        let ratio = a.opt::<i64>("ref_ratio")?;
        if l + 1 < n_levels {
            let r = ratio.ok_or_else(|| {
                at.err("missing attribute 'ref_ratio' (needed below the finest level)")
            })?;
            ref_ratios.push(positive(r, at, "ref_ratio")?);
        } else if let Some(r) = ratio {
            finest_ref_ratio = positive(r, at, "ref_ratio")?;
        }
        let step = match a.opt::<i64>("steps")? {
            Some(s) => u64::try_from(s).map_err(|_| at.err(format!("steps is {s}")))?,
            None => 0,
        };
        if l == 0 {
            prob_lo = a.opt_real_vect("prob_lo")?.unwrap_or([0.0; 3]);
            prob_hi = match a.opt_real_vect("prob_hi")? {
                Some(hi) => hi,
                None => derived_prob_hi(prob_lo, &domain, dx),
            };
        }
        let meta = LevelMeta {
            dt: a.opt::<f64>("dt")?,
            ..read_ghosts(&g, at, n_vars)?
        };
        let cover = cover.map(|(level, boxes)| if l == level { boxes } else { &[] });
        let patches = read_patches(&g, at, n_vars, meta.output_ghost, cover)?;
        levels.push(Level {
            dx,
            domain,
            step,
            patches,
        });
        metas.push(meta);
    }
    let h = Hierarchy {
        vars,
        time,
        prob_lo,
        prob_hi,
        centering: Centering::Cell,
        ref_ratios,
        levels,
    };
    h.check().map_err(|e| at.err(e.to_string()))?;
    let meta = Meta {
        iteration,
        max_level,
        finest_ref_ratio,
        levels: metas,
    };
    Ok((h, meta))
}

/// Writes `h` as a Chombo HDF5 file in GRChombo's layout, with the ghost widths, `dt` and
/// other facts of `meta` (see the module documentation), atomically.
///
/// # Errors
/// [`GrError::Hdf5`] naming the file and level if `h` cannot be written in this layout: it
/// is not cell-centred, has no level, its shapes disagree ([`Hierarchy::check`]), `meta` has
/// another number of levels, a ghost width is negative or larger than a patch, an index or
/// count does not fit 32 bits, a name is not ASCII or longer than [`MAX_NAME_LEN`], `dx` is
/// not positive; or if the HDF5 library fails. [`GrError::Io`] if the temporary file cannot
/// be created, synced or renamed.
pub fn write(path: &Path, h: &Hierarchy, meta: &Meta) -> Result<()> {
    let at = At { path, level: None };
    check_writable(h, meta, at)?;
    write_atomic_path(path, |tmp| {
        let file = h5::File::create(tmp).ctx(at, "creating the temporary file")?;
        write_root(&file, h, meta, at)?;
        for (l, (level, lm)) in h.levels.iter().zip(&meta.levels).enumerate() {
            let at = at.at_level(l);
            let g = file
                .create_group(&format!("level_{l}"))
                .ctx(at, "creating the group")?;
            let ratio = h
                .ref_ratios
                .get(l)
                .copied()
                .unwrap_or(meta.finest_ref_ratio);
            write_level_attrs(&g, h, level, l, ratio, lm.dt, at)?;
            write_patches(&g, level, lm, h.vars.len(), at)?;
        }
        file.close().ctx(at, "closing the file")
    })
}

/// Where a problem is: the file and, within it, the level.
#[derive(Clone, Copy)]
struct At<'a> {
    path: &'a Path,
    level: Option<usize>,
}

impl At<'_> {
    fn at_level(self, l: usize) -> Self {
        At {
            level: Some(l),
            ..self
        }
    }

    fn err(self, what: impl Into<String>) -> GrError {
        GrError::Hdf5 {
            path: self.path.to_path_buf(),
            level: self.level,
            what: what.into(),
        }
    }
}

/// Turns an HDF5 library error into a [`GrError::Hdf5`] saying what was being done.
trait Ctx<T> {
    fn ctx(self, at: At<'_>, doing: &str) -> Result<T>;
}

impl<T> Ctx<T> for h5::Result<T> {
    fn ctx(self, at: At<'_>, doing: &str) -> Result<T> {
        self.map_err(|e| at.err(format!("{doing}: {e}")))
    }
}

/// A box as Chombo stores it: inclusive corners, 32-bit.
#[derive(H5Type, Clone, Copy, Debug)]
#[repr(C)]
struct H5Box {
    lo_i: i32,
    lo_j: i32,
    lo_k: i32,
    hi_i: i32,
    hi_j: i32,
    hi_k: i32,
}

/// An integer vector as Chombo stores it (`ghost`, `outputGhost`).
#[derive(H5Type, Clone, Copy, Debug)]
#[repr(C)]
struct H5IntVect {
    intvecti: i32,
    intvectj: i32,
    intvectk: i32,
}

/// A real vector as Chombo stores it.
#[derive(H5Type, Clone, Copy, Debug)]
#[repr(C)]
struct H5RealVect {
    x: f64,
    y: f64,
    z: f64,
}

/// The [`IndexBox`] of a stored box.
fn to_box(b: H5Box, at: At<'_>, what: &str) -> Result<IndexBox> {
    let lo = [b.lo_i, b.lo_j, b.lo_k].map(i64::from);
    let hi = [b.hi_i, b.hi_j, b.hi_k].map(i64::from);
    IndexBox::new(lo, hi).map_err(|_| at.err(format!("{what}: hi {hi:?} is below lo {lo:?}")))
}

/// The stored form of a box.
fn from_box(b: &IndexBox, at: At<'_>, what: &str) -> Result<H5Box> {
    let [lo_i, lo_j, lo_k] = to_i32s(b.lo, at, what)?;
    let [hi_i, hi_j, hi_k] = to_i32s(b.hi, at, what)?;
    Ok(H5Box {
        lo_i,
        lo_j,
        lo_k,
        hi_i,
        hi_j,
        hi_k,
    })
}

/// Indices as 32-bit integers.
fn to_i32s(v: [i64; 3], at: At<'_>, what: &str) -> Result<[i32; 3]> {
    let [a, b, c] = v.map(i32::try_from);
    match (a, b, c) {
        (Ok(a), Ok(b), Ok(c)) => Ok([a, b, c]),
        _ => Err(at.err(format!("{what} {v:?} does not fit 32-bit integers"))),
    }
}

/// A positive count or ratio as `usize`.
fn positive(v: i64, at: At<'_>, name: &str) -> Result<usize> {
    usize::try_from(v)
        .ok()
        .filter(|&n| n > 0)
        .ok_or_else(|| at.err(format!("{name} is {v}, not a positive integer")))
}

/// `prob_hi` as it follows from `prob_lo`, level 0's domain and spacing (cell-centred).
fn derived_prob_hi(prob_lo: [f64; 3], domain: &IndexBox, dx: f64) -> [f64; 3] {
    std::array::from_fn(|d| prob_lo[d] + (domain.hi[d] + 1) as f64 * dx)
}

/// The number of values of `n_vars` components over `bx`, if it fits `u64`.
fn n_values(bx: &IndexBox, n_vars: usize) -> Option<u64> {
    bx.shape()
        .iter()
        .try_fold(n_vars as u64, |n, &s| n.checked_mul(s as u64))
}

/// A subgroup that must exist.
fn group(parent: &h5::Group, at: At<'_>, name: &str) -> Result<h5::Group> {
    if !parent.link_exists(name) {
        return Err(at.err(format!("missing group '{name}'")));
    }
    parent
        .group(name)
        .ctx(at, &format!("opening group '{name}'"))
}

/// A dataset that must exist.
fn dataset(parent: &h5::Group, at: At<'_>, name: &str) -> Result<h5::Dataset> {
    if !parent.link_exists(name) {
        return Err(at.err(format!("missing dataset '{name}'")));
    }
    parent
        .dataset(name)
        .ctx(at, &format!("opening dataset '{name}'"))
}

/// The attributes of one group, read as scalars or 1-element arrays.
struct Attrs<'a> {
    loc: &'a Location,
    names: Vec<String>,
    at: At<'a>,
}

impl<'a> Attrs<'a> {
    fn of(loc: &'a Location, at: At<'a>) -> Result<Self> {
        let names = loc.attr_names().ctx(at, "listing attributes")?;
        Ok(Attrs { loc, names, at })
    }

    /// The attribute, if present.
    fn attr(&self, name: &str) -> Result<Option<h5::Attribute>> {
        if !self.names.iter().any(|n| n == name) {
            return Ok(None);
        }
        let a = self
            .loc
            .attr(name)
            .ctx(self.at, &format!("opening attribute '{name}'"))?;
        Ok(Some(a))
    }

    fn required(&self, name: &str) -> Result<h5::Attribute> {
        self.attr(name)?
            .ok_or_else(|| self.at.err(format!("missing attribute '{name}'")))
    }

    /// The one value of attribute `a`.
    fn one<T: H5Type>(&self, a: &h5::Attribute, name: &str) -> Result<T> {
        let v = a
            .read_raw::<T>()
            .ctx(self.at, &format!("reading attribute '{name}'"))?;
        let n = v.len();
        <[T; 1]>::try_from(v).map(|[x]| x).map_err(|_| {
            self.at
                .err(format!("attribute '{name}' has {n} values, expected 1"))
        })
    }

    fn get<T: H5Type>(&self, name: &str) -> Result<T> {
        self.one(&self.required(name)?, name)
    }

    fn opt<T: H5Type>(&self, name: &str) -> Result<Option<T>> {
        self.attr(name)?.map(|a| self.one(&a, name)).transpose()
    }

    /// A non-negative count.
    fn count(&self, name: &str) -> Result<usize> {
        let v = self.get::<i64>(name)?;
        usize::try_from(v).map_err(|_| self.at.err(format!("{name} is {v}")))
    }

    /// A string attribute: fixed or variable length, ASCII or UTF-8.
    fn string(&self, name: &str) -> Result<String> {
        let a = self.required(name)?;
        let desc = a
            .dtype()
            .and_then(|t| t.to_descriptor())
            .ctx(self.at, &format!("reading the type of attribute '{name}'"))?;
        let bytes = match desc {
            TypeDescriptor::FixedAscii(n) if n <= MAX_NAME_LEN => self
                .one::<FixedAscii<MAX_NAME_LEN>>(&a, name)?
                .as_bytes()
                .to_vec(),
            TypeDescriptor::FixedUnicode(n) if n <= MAX_NAME_LEN => self
                .one::<FixedUnicode<MAX_NAME_LEN>>(&a, name)?
                .as_bytes()
                .to_vec(),
            TypeDescriptor::VarLenAscii => self.one::<VarLenAscii>(&a, name)?.as_bytes().to_vec(),
            TypeDescriptor::VarLenUnicode => {
                self.one::<VarLenUnicode>(&a, name)?.as_bytes().to_vec()
            }
            other => {
                return Err(self.at.err(format!(
                    "attribute '{name}' is {other}, not a string of at most {MAX_NAME_LEN} bytes"
                )))
            }
        };
        String::from_utf8(bytes)
            .map_err(|_| self.at.err(format!("attribute '{name}' is not valid text")))
    }

    /// A real vector: an array of 3 (AMReX) or a compound `x`, `y`, `z` (Chombo).
    fn opt_real_vect(&self, name: &str) -> Result<Option<[f64; 3]>> {
        let Some(a) = self.attr(name)? else {
            return Ok(None);
        };
        let reading = format!("reading attribute '{name}'");
        let compound = matches!(
            a.dtype()
                .and_then(|t| t.to_descriptor())
                .ctx(self.at, &reading)?,
            TypeDescriptor::Compound(_)
        );
        let v = if compound {
            let H5RealVect { x, y, z } = self.one::<H5RealVect>(&a, name)?;
            vec![x, y, z]
        } else {
            a.read_raw::<f64>().ctx(self.at, &reading)?
        };
        let n = v.len();
        <[f64; 3]>::try_from(v).map(Some).map_err(|_| {
            self.at
                .err(format!("attribute '{name}' has {n} values, expected 3"))
        })
    }

    /// An integer vector (`ghost`, `outputGhost`), if present.
    fn opt_int_vect(&self, name: &str) -> Result<Option<[i64; 3]>> {
        Ok(self
            .opt::<H5IntVect>(name)?
            .map(|v| [v.intvecti, v.intvectj, v.intvectk].map(i64::from)))
    }
}

/// The ghost widths of a level from its `data_attributes` (0 without it). A file with only
/// `ghost` stored its data with those ghosts (Chombo's older files).
fn read_ghosts(g: &h5::Group, at: At<'_>, n_vars: usize) -> Result<LevelMeta> {
    let name = "data_attributes";
    if !g.link_exists(name) {
        return Ok(LevelMeta::default());
    }
    let da = group(g, at, name)?;
    let a = Attrs::of(&da, at)?;
    if let Some(c) = a.opt::<i64>("comps")? {
        if usize::try_from(c).ok() != Some(n_vars) {
            return Err(at.err(format!(
                "data_attributes/comps is {c}, but num_components is {n_vars}"
            )));
        }
    }
    let ghost = a.opt_int_vect("ghost")?.unwrap_or([0; 3]);
    let output_ghost = a.opt_int_vect("outputGhost")?.unwrap_or(ghost);
    for (what, v) in [("ghost", ghost), ("outputGhost", output_ghost)] {
        if v.iter().any(|&x| x < 0) {
            return Err(at.err(format!("data_attributes/{what} is {v:?}, negative")));
        }
    }
    Ok(LevelMeta {
        dt: None,
        ghost,
        output_ghost,
    })
}

/// The patches of a level: its boxes grown by `output_ghost`, with their values (those
/// that meet one of `cover`, if given).
fn read_patches(
    g: &h5::Group,
    at: At<'_>,
    n_vars: usize,
    output_ghost: [i64; 3],
    cover: Option<&[IndexBox]>,
) -> Result<Vec<Patch>> {
    let boxes = dataset(g, at, "boxes")?
        .read_raw::<H5Box>()
        .ctx(at, "reading dataset 'boxes'")?;
    let offsets = dataset(g, at, "data:offsets=0")?
        .read_raw::<i64>()
        .ctx(at, "reading dataset 'data:offsets=0'")?;
    let data = dataset(g, at, "data:datatype=0")?;
    let is_float = matches!(
        data.dtype().and_then(|t| t.to_descriptor()),
        Ok(TypeDescriptor::Float(_))
    );
    if !is_float {
        return Err(at.err("dataset 'data:datatype=0' does not hold floating-point values"));
    }
    if offsets.len() != boxes.len() + 1 {
        return Err(at.err(format!(
            "dataset 'data:offsets=0' has {} entries, expected one per box + 1 = {}",
            offsets.len(),
            boxes.len() + 1
        )));
    }
    if offsets[0] != 0 {
        return Err(at.err(format!(
            "dataset 'data:offsets=0' starts at {}, not 0",
            offsets[0]
        )));
    }
    let n_stored = data.size() as u64;
    let mut patches = Vec::with_capacity(boxes.len());
    for (b, stored) in boxes.iter().enumerate() {
        let valid = to_box(*stored, at, &format!("box {b}"))?;
        let bx = valid.grow_by(output_ghost);
        let want = n_values(&bx, n_vars);
        let (start, end) = (offsets[b], offsets[b + 1]);
        let got = end.checked_sub(start).and_then(|n| u64::try_from(n).ok());
        if want.is_none() || got != want {
            return Err(at.err(format!(
                "box {b} {valid}: dataset 'data:offsets=0' gives it {} values ({start} to \
                 {end}), but {n_vars} components over {bx} (outputGhost {output_ghost:?}) \
                 are {}",
                end.wrapping_sub(start),
                want.map_or("too many".into(), |n| n.to_string()),
            )));
        }
        // Both are non-negative here: offsets[0] = 0 and every difference is.
        let (start, end) = (start as u64, end as u64);
        if end > n_stored {
            return Err(at.err(format!(
                "box {b} {valid}: dataset 'data:offsets=0' points past the {n_stored} values \
                 of 'data:datatype=0' (to {end})"
            )));
        }
        if cover.is_some_and(|c| c.iter().all(|x| x.intersect(&bx).is_none())) {
            continue;
        }
        let mut patch = Patch::zeros(bx, n_vars);
        if end > start {
            let values = data
                .read_slice_1d::<f64, _>(start as usize..end as usize)
                .ctx(at, &format!("reading box {b} of dataset 'data:datatype=0'"))?;
            let [nx, ny, nz] = bx.shape();
            // Component slowest, then z, y, x fastest: standard order of (var, z, y, x).
            let view =
                ArrayView4::from_shape((n_vars, nz, ny, nx), values.as_slice().unwrap_or_default())
                    .map_err(|e| at.err(format!("box {b}: {e}")))?;
            patch.data.assign(&view.permuted_axes([0, 3, 2, 1]));
        }
        patches.push(patch);
    }
    let total = offsets[boxes.len()] as u64;
    if total != n_stored {
        return Err(at.err(format!(
            "dataset 'data:offsets=0' ends at {total}, but 'data:datatype=0' holds {n_stored} \
             values"
        )));
    }
    Ok(patches)
}

/// Checks everything [`write()`] needs of `h` and `meta` before a file is created.
fn check_writable(h: &Hierarchy, meta: &Meta, at: At<'_>) -> Result<()> {
    h.check().map_err(|e| at.err(e.to_string()))?;
    if h.centering != Centering::Cell {
        return Err(at.err("Chombo files hold cell-centred data; this hierarchy is not"));
    }
    if h.levels.is_empty() {
        return Err(at.err("the hierarchy has no level"));
    }
    if meta.levels.len() != h.levels.len() {
        return Err(at.err(format!(
            "the metadata has {} levels, the hierarchy {}",
            meta.levels.len(),
            h.levels.len()
        )));
    }
    for (i, v) in h.vars.iter().enumerate() {
        if !v.is_ascii() || v.len() > MAX_NAME_LEN {
            return Err(at.err(format!(
                "variable {i} '{v}' is not an ASCII name of at most {MAX_NAME_LEN} bytes"
            )));
        }
    }
    let ints = [
        ("num_components", h.vars.len() as u64),
        ("num_levels", h.levels.len() as u64),
        ("finest ref_ratio", meta.finest_ref_ratio as u64),
    ];
    let ratios = h.ref_ratios.iter().map(|&r| ("ref_ratio", r as u64));
    for (what, v) in ints.into_iter().chain(ratios) {
        if i32::try_from(v).is_err() {
            return Err(at.err(format!("{what} {v} does not fit a 32-bit integer")));
        }
    }
    for (what, v) in [("iteration", meta.iteration), ("max_level", meta.max_level)] {
        if let Some(v) = v.filter(|&v| i32::try_from(v).is_err()) {
            return Err(at.err(format!("{what} {v} does not fit a 32-bit integer")));
        }
    }
    for (l, (level, lm)) in h.levels.iter().zip(&meta.levels).enumerate() {
        let at = at.at_level(l);
        if !(level.dx.is_finite() && level.dx > 0.0) {
            return Err(at.err(format!("dx is {}, not a positive number", level.dx)));
        }
        if i32::try_from(level.step).is_err() {
            return Err(at.err(format!(
                "steps {} does not fit a 32-bit integer",
                level.step
            )));
        }
        from_box(&level.domain, at, "prob_domain")?;
        for (what, g) in [("ghost", lm.ghost), ("outputGhost", lm.output_ghost)] {
            if g.iter().any(|&x| x < 0) {
                return Err(at.err(format!("{what} {g:?} is negative")));
            }
            to_i32s(g, at, what)?;
        }
        for (b, p) in level.patches.iter().enumerate() {
            let v = lm.valid_box(p);
            let valid = IndexBox::new(v.lo, v.hi).map_err(|_| {
                at.err(format!(
                    "patch {b} {} is smaller than its outputGhost {:?} on both sides",
                    p.bx, lm.output_ghost
                ))
            })?;
            from_box(&valid, at, &format!("patch {b}"))?;
        }
    }
    Ok(())
}

/// Writes a scalar attribute.
fn put<T: H5Type>(loc: &Location, at: At<'_>, name: &str, v: &T) -> Result<()> {
    loc.new_attr::<T>()
        .create(name)
        .and_then(|a| a.write_scalar(v))
        .ctx(at, &format!("writing attribute '{name}'"))
}

/// Writes a scalar integer attribute, 32-bit as Chombo does ([`check_writable`] checked the
/// range).
fn put_int(loc: &Location, at: At<'_>, name: &str, v: i64) -> Result<()> {
    let v = i32::try_from(v).map_err(|_| at.err(format!("{name} {v} does not fit 32 bits")))?;
    put(loc, at, name, &v)
}

/// Writes a fixed-length ASCII string attribute of the string's own length.
fn put_str(loc: &Location, at: At<'_>, name: &str, s: &str) -> Result<()> {
    let v = FixedAscii::<MAX_NAME_LEN>::from_ascii(s).map_err(|e| {
        at.err(format!(
            "attribute '{name}': '{s}' is not ASCII of at most {MAX_NAME_LEN} bytes: {e}"
        ))
    })?;
    loc.new_attr_builder()
        .with_data_as(
            ndarray::aview0(&v),
            &TypeDescriptor::FixedAscii(s.len().max(1)),
        )
        .create(name)
        .map(drop)
        .ctx(at, &format!("writing attribute '{name}'"))
}

/// Writes an integer vector attribute (`ghost`, `outputGhost`).
fn put_int_vect(loc: &Location, at: At<'_>, name: &str, v: [i64; 3]) -> Result<()> {
    let [intvecti, intvectj, intvectk] = to_i32s(v, at, name)?;
    let v = H5IntVect {
        intvecti,
        intvectj,
        intvectk,
    };
    put(loc, at, name, &v)
}

/// Writes a real vector attribute as Chombo's compound `x`, `y`, `z`.
fn put_real_vect(loc: &Location, at: At<'_>, name: &str, [x, y, z]: [f64; 3]) -> Result<()> {
    put(loc, at, name, &H5RealVect { x, y, z })
}

/// The root attributes and `Chombo_global`.
fn write_root(file: &h5::File, h: &Hierarchy, meta: &Meta, at: At<'_>) -> Result<()> {
    for (i, v) in h.vars.iter().enumerate() {
        put_str(file, at, &format!("component_{i}"), v)?;
    }
    put_int(file, at, "num_components", h.vars.len() as i64)?;
    put_int(file, at, "num_levels", h.levels.len() as i64)?;
    put(file, at, "time", &h.time)?;
    if let Some(it) = meta.iteration {
        put_int(file, at, "iteration", it)?;
    }
    if let Some(ml) = meta.max_level {
        put_int(file, at, "max_level", ml)?;
    }
    let global = file
        .create_group("Chombo_global")
        .ctx(at, "creating group 'Chombo_global'")?;
    put_int(&global, at, "SpaceDim", 3)?;
    // Chombo checks the precision of its reals against this attribute's type.
    put(&global, at, "testReal", &0.0_f64)
}

/// The attributes of group `level_l`.
fn write_level_attrs(
    g: &h5::Group,
    h: &Hierarchy,
    level: &Level,
    l: usize,
    ratio: usize,
    dt: Option<f64>,
    at: At<'_>,
) -> Result<()> {
    put(g, at, "dx", &level.dx)?;
    if let Some(dt) = dt {
        put(g, at, "dt", &dt)?;
    }
    put(g, at, "time", &h.time)?;
    put(
        g,
        at,
        "prob_domain",
        &from_box(&level.domain, at, "prob_domain")?,
    )?;
    put_int(g, at, "ref_ratio", ratio as i64)?;
    if level.step != 0 {
        put_int(g, at, "steps", level.step as i64)?;
    }
    if l == 0 {
        if h.prob_lo != [0.0; 3] {
            put_real_vect(g, at, "prob_lo", h.prob_lo)?;
        }
        let derived = derived_prob_hi(h.prob_lo, &level.domain, level.dx);
        if h.prob_hi.map(f64::to_bits) != derived.map(f64::to_bits) {
            put_real_vect(g, at, "prob_hi", h.prob_hi)?;
        }
    }
    Ok(())
}

/// The datasets of a level and its `data_attributes`.
fn write_patches(
    g: &h5::Group,
    level: &Level,
    lm: &LevelMeta,
    n_vars: usize,
    at: At<'_>,
) -> Result<()> {
    let boxes = level
        .patches
        .iter()
        .enumerate()
        .map(|(b, p)| from_box(&lm.valid_box(p), at, &format!("patch {b}")))
        .collect::<Result<Vec<_>>>()?;
    g.new_dataset_builder()
        .with_data(&boxes[..])
        .create("boxes")
        .ctx(at, "writing dataset 'boxes'")?;
    let mut offsets = Vec::with_capacity(level.patches.len() + 1);
    offsets.push(0_i64);
    for p in &level.patches {
        let n = p.data.len() as i64;
        offsets.push(offsets[offsets.len() - 1] + n);
    }
    let total = offsets[offsets.len() - 1] as usize;
    g.new_dataset_builder()
        .with_data(&offsets[..])
        .create("data:offsets=0")
        .ctx(at, "writing dataset 'data:offsets=0'")?;
    let data = g
        .new_dataset::<f64>()
        .shape(total)
        .create("data:datatype=0")
        .ctx(at, "creating dataset 'data:datatype=0'")?;
    for (b, p) in level.patches.iter().enumerate() {
        if p.data.is_empty() {
            continue;
        }
        // Component slowest, then z, y, x fastest.
        let values: Vec<f64> = p
            .data
            .view()
            .permuted_axes([0, 3, 2, 1])
            .iter()
            .copied()
            .collect();
        let start = offsets[b] as usize;
        data.write_slice(&values[..], start..start + values.len())
            .ctx(at, &format!("writing box {b} of dataset 'data:datatype=0'"))?;
    }
    let da = g
        .create_group("data_attributes")
        .ctx(at, "creating group 'data_attributes'")?;
    put_int(&da, at, "comps", n_vars as i64)?;
    put_int_vect(&da, at, "ghost", lm.ghost)?;
    put_str(&da, at, "objectType", "FArrayBox")?;
    put_int_vect(&da, at, "outputGhost", lm.output_ghost)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_values_without_overflow() {
        let b = IndexBox::new([0; 3], [1, 2, 3]).unwrap();
        assert_eq!(n_values(&b, 5), Some(5 * 2 * 3 * 4));
        let huge = IndexBox::new([i32::MIN as i64; 3], [i32::MAX as i64; 3]).unwrap();
        assert_eq!(n_values(&huge, 31), None);
    }

    #[test]
    fn valid_box_undoes_the_ghosts() {
        let valid = IndexBox::new([0, 0, 0], [7, 7, 3]).unwrap();
        let lm = LevelMeta {
            output_ghost: [3, 2, 1],
            ..LevelMeta::default()
        };
        let p = Patch::zeros(valid.grow_by(lm.output_ghost), 1);
        assert_eq!(lm.valid_box(&p), valid);
    }
}
