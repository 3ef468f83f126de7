//! Reader and writer for AMReX plotfiles (`HyperCLaw-V1.1`), the output format of AMReX
//! codes such as GRTeclyn, in pure Rust.
//!
//! A plotfile is a folder:
//!
//! ```text
//! plt00032/
//!   Header                text: variables, time, geometry, the levels and their boxes
//!   Level_0/Cell_H        text (a VisMF header): the boxes of level 0, where the data of
//!                         each box (its FAB) lies, and its min and max per variable
//!   Level_0/Cell_D_00000  binary: FABs one after another (one or more such files)
//!   Level_1/...
//! ```
//!
//! **`Header`**, one item a line: the version `HyperCLaw-V1.1`; the number of variables and
//! their names; the number of dimensions (3); the time; the finest level `f`; `prob_lo` and
//! `prob_hi` (3 numbers each); the `f` refinement ratios; the index box of the domain of each
//! level, `((lo) (hi) (type))`, all on one line; the step of each level; the grid spacing of
//! each level (a line each); the coordinate system (0, Cartesian); the boundary width; then
//! for each level `level nboxes time`, its step, for each box one `lo hi` line per axis in
//! physical coordinates, and the path of its data, `Level_N/Cell`.
//!
//! **`Cell_H`** (VisMF header version 1): the version (1); how it was written (0 or 1); the
//! number of components; the ghost width; the boxes, `(n 0`, a box a line, `)`; the number of
//! FABs and a line `FabOnDisk: Cell_D_xxxxx OFFSET` for each; then the min and the max of
//! each FAB's components: `nfabs,ncomp` and a line per FAB of comma-terminated values.
//!
//! **A FAB** at its offset in a `Cell_D` file: a text line
//! `FAB ((8, (64 11 52 0 1 12 0 1023)),(8, (8 7 6 5 4 3 2 1)))((lo) (hi) (type)) ncomp`,
//! whose first part (AMReX's `RealDescriptor`) gives the floating-point format — IEEE double
//! `(64 11 52 0 1 12 0 1023)` or single `(32 8 23 0 1 9 0 127)` — and the byte order:
//! `(8 7 … 1)` is little-endian, `(1 2 … 8)` big-endian; then the values, all of component
//! 0 with x fastest, then component 1, and so on. The FAB's box is the `Cell_H` box grown by
//! the ghost width.
//!
//! The reader accepts IEEE `f64` and `f32` FABs in either byte order and returns `f64`; it
//! reads one FAB at a time (several in parallel), seeking to its offset and reading only its
//! bytes, so that its peak memory is at most about twice the data of one level. Every size
//! read from a file is checked against the file's real length before anything is allocated,
//! and every error names the file and, where known, the level, box and variable. Only
//! cell-centred data in Cartesian coordinates with one grid spacing per level and domains that
//! start at index 0 (the data model of [`Hierarchy`]; AMReX places index `i` at
//! `prob_lo + (i − domain_lo + ½)·dx`) is accepted; nodal boxes are rejected. Non-finite values are returned as
//! they are; the caller validates them (e.g. with [`crate::check_finite`]).
//!
//! The writer writes what AMReX writes on x86: `f64` little-endian, `Cell_H` with min and max
//! lines, one `Cell_D_00000` per level, so that AMReX, yt and VisIt can read the result. It
//! writes into a temporary folder beside the destination and then renames it over the
//! destination.

use std::fs::{self, File};
use std::io::{self, BufWriter, Read, Seek, SeekFrom, Write};
use std::path::{Component, Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use ndarray::Array4;
use rayon::prelude::*;

use crate::amr::{Centering, Hierarchy, IndexBox, Level, Patch};
use crate::error::{index_u32, GrError, Result};
use crate::io::grtl::io_err;
use crate::parallel::Comm;

/// The plotfile version this module reads and writes.
pub const VERSION: &str = "HyperCLaw-V1.1";

/// The IEEE double format in a FAB header: bits, exponent bits, mantissa bits, sign bit,
/// exponent start, mantissa start, (unused) and exponent bias.
const IEEE_DOUBLE: [i64; 8] = [64, 11, 52, 0, 1, 12, 0, 1023];
/// The IEEE single format in a FAB header (as [`IEEE_DOUBLE`]).
const IEEE_FLOAT: [i64; 8] = [32, 8, 23, 0, 1, 9, 0, 127];
/// The longest FAB header line read (a real one has some 100 bytes).
const MAX_FAB_HEADER: usize = 4096;
/// The deepest nesting of parentheses accepted (a FAB header has 3).
const MAX_DEPTH: usize = 8;
/// Edge of the point tiles of [`transpose`].
const TILE: usize = 8;

/// The contents of a plotfile's `Header` (see the [module documentation](self)).
#[derive(Clone, Debug, PartialEq)]
pub struct Header {
    /// The variable names, in file order.
    pub vars: Vec<String>,
    /// Simulation time.
    pub time: f64,
    /// The low corner of the problem domain.
    pub prob_lo: [f64; 3],
    /// The high corner of the problem domain.
    pub prob_hi: [f64; 3],
    /// Refinement ratio from level `l` to `l + 1` (one entry fewer than `levels`).
    pub ref_ratios: Vec<usize>,
    /// The levels, coarsest first.
    pub levels: Vec<LevelHeader>,
}

/// What a plotfile's `Header` says about one level.
#[derive(Clone, Debug, PartialEq)]
pub struct LevelHeader {
    /// The index box of the problem domain at this level's resolution.
    pub domain: IndexBox,
    /// The level's step count.
    pub step: u64,
    /// The grid spacing along x, y and z.
    pub dx: [f64; 3],
    /// The level's time.
    pub time: f64,
    /// Each box's physical extent, `[lo, hi]` along x, y and z.
    pub boxes: Vec<[[f64; 2]; 3]>,
    /// The path of the level's data relative to the plotfile folder, e.g. `Level_0/Cell`
    /// (its VisMF header is this path with `_H` appended).
    pub cell_path: String,
}

/// The contents of a level's `Cell_H` (a VisMF header, version 1).
#[derive(Clone, Debug, PartialEq)]
pub struct CellHeader {
    /// The number of components (variables) of each FAB.
    pub ncomp: usize,
    /// The ghost width along x, y and z: each FAB covers its box grown by it.
    pub nghost: [usize; 3],
    /// The boxes (without ghosts), in file order.
    pub boxes: Vec<IndexBox>,
    /// Where each box's FAB lies, in the order of `boxes`.
    pub fabs: Vec<FabOnDisk>,
    /// The minimum of each component of each FAB, axes (FAB, component); empty if the file
    /// records none.
    pub min: Vec<Vec<f64>>,
    /// The maximum of each component of each FAB, as `min`.
    pub max: Vec<Vec<f64>>,
}

/// Where one FAB lies: a `Cell_D` file in the level's folder and a byte offset in it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct FabOnDisk {
    /// The file name, e.g. `Cell_D_00000`.
    pub file: String,
    /// The byte offset of the FAB's header line in the file.
    pub offset: u64,
}

/// The floating-point format of a FAB's values.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RealFormat {
    /// Bytes per value: 8 (IEEE double) or 4 (IEEE single).
    pub bytes: usize,
    /// Whether the bytes of a value are stored least significant first.
    pub little_endian: bool,
}

/// The header line of one FAB.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FabHeader {
    /// The format of the values that follow.
    pub format: RealFormat,
    /// The box the values cover (the `Cell_H` box grown by the ghost width).
    pub bx: IndexBox,
    /// The number of components.
    pub ncomp: usize,
    /// The length of the header line in bytes, its newline included: the values start at
    /// this offset from the FAB's.
    pub len: usize,
}

// ---------------------------------------------------------------------------------------
// Parsing
// ---------------------------------------------------------------------------------------

/// A parse failure before it is placed in its file.
struct Fail {
    line: Option<usize>,
    level: Option<usize>,
    patch: Option<usize>,
    var: Option<String>,
    what: String,
}

impl Fail {
    fn new(what: impl Into<String>) -> Self {
        Fail {
            line: None,
            level: None,
            patch: None,
            var: None,
            what: what.into(),
        }
    }

    fn patch(mut self, b: usize) -> Self {
        self.patch.get_or_insert(b);
        self
    }

    fn level(mut self, l: usize) -> Self {
        self.level.get_or_insert(l);
        self
    }

    /// The error, placed in `path` (and `level`, where the failure does not know its own).
    fn at(self, path: &Path, level: Option<usize>) -> GrError {
        let what = match self.line {
            Some(l) => format!("line {l}: {}", self.what),
            None => self.what,
        };
        GrError::Format {
            path: path.to_path_buf(),
            level: self.level.or(level).map(index_u32),
            patch: self.patch.map(index_u32),
            var: self.var,
            what,
        }
    }
}

type Parse<T> = std::result::Result<T, Fail>;

/// At most 40 characters of `s`, for messages about untrusted text.
fn clip(s: &str) -> String {
    let mut c: String = s.chars().take(40).collect();
    if c.len() < s.len() {
        c.push('…');
    }
    c
}

/// `tok` as a `T`, or a message naming `what`.
fn num<T: std::str::FromStr>(tok: &str, what: &str) -> std::result::Result<T, String> {
    tok.parse()
        .map_err(|_| format!("'{}' is not a valid {what}", clip(tok)))
}

/// A cursor over the lines of a text file, counting them for messages.
struct Lines<'a> {
    lines: std::str::Lines<'a>,
    n: usize,
}

impl<'a> Lines<'a> {
    fn new(text: &'a str) -> Self {
        Lines {
            lines: text.lines(),
            n: 0,
        }
    }

    /// A failure at the current line.
    fn fail(&self, what: impl Into<String>) -> Fail {
        let mut f = Fail::new(what);
        f.line = Some(self.n.max(1));
        f
    }

    /// The next line, trimmed.
    fn next(&mut self, what: &str) -> Parse<&'a str> {
        match self.lines.next() {
            Some(l) => {
                self.n += 1;
                Ok(l.trim())
            }
            None => {
                let mut f = Fail::new(format!("the file ends where {what} should be"));
                f.line = Some(self.n + 1);
                Err(f)
            }
        }
    }

    /// The next line that is not blank, trimmed; `None` at the end of the file.
    fn next_nonblank(&mut self) -> Option<&'a str> {
        for l in self.lines.by_ref() {
            self.n += 1;
            if !l.trim().is_empty() {
                return Some(l.trim());
            }
        }
        None
    }

    /// The next line as one value.
    fn one<T: std::str::FromStr>(&mut self, what: &str) -> Parse<T> {
        let l = self.next(what)?;
        num(l, what).map_err(|m| self.fail(m))
    }

    /// The next line as exactly `n` values separated by blanks.
    fn many<T: std::str::FromStr>(&mut self, n: usize, what: &str) -> Parse<Vec<T>> {
        let l = self.next(what)?;
        let v = l
            .split_whitespace()
            .map(|t| num(t, what))
            .collect::<std::result::Result<Vec<T>, String>>()
            .map_err(|m| self.fail(m))?;
        if v.len() != n {
            return Err(self.fail(format!("expected {n} values ({what}), found {}", v.len())));
        }
        Ok(v)
    }

    /// The next line as 3 finite numbers.
    fn three(&mut self, what: &str) -> Parse<[f64; 3]> {
        let v = self.many::<f64>(3, what)?;
        let a = [v[0], v[1], v[2]];
        if a.iter().any(|x| !x.is_finite()) {
            return Err(self.fail(format!("{what} {a:?} is not finite")));
        }
        Ok(a)
    }
}

/// A parenthesised item of a box or a FAB header: an integer or a list.
enum Item {
    Int(i64),
    List(Vec<Item>),
}

/// The items of `s`: integers and parenthesised lists, separated by blanks or commas.
fn items(s: &str) -> std::result::Result<Vec<Item>, String> {
    let b = s.as_bytes();
    let mut stack: Vec<Vec<Item>> = vec![Vec::new()];
    let mut i = 0;
    while i < b.len() {
        match b[i] {
            b'(' => {
                if stack.len() > MAX_DEPTH {
                    return Err(format!("parentheses nested deeper than {MAX_DEPTH}"));
                }
                stack.push(Vec::new());
                i += 1;
            }
            b')' => {
                let (Some(list), Some(_)) = (stack.pop(), stack.last()) else {
                    return Err("unbalanced ')'".into());
                };
                if let Some(parent) = stack.last_mut() {
                    parent.push(Item::List(list));
                }
                i += 1;
            }
            c if c == b',' || c.is_ascii_whitespace() => i += 1,
            _ => {
                let start = i;
                while i < b.len()
                    && !matches!(b[i], b'(' | b')' | b',')
                    && !b[i].is_ascii_whitespace()
                {
                    i += 1;
                }
                // `start` and `i` sit next to ASCII bytes or at the ends: char boundaries.
                let tok = s.get(start..i).unwrap_or_default();
                let v = num::<i64>(tok, "integer")?;
                if let Some(top) = stack.last_mut() {
                    top.push(Item::Int(v));
                }
            }
        }
    }
    match (stack.pop(), stack.is_empty()) {
        (Some(top), true) => Ok(top),
        _ => Err("unbalanced '('".into()),
    }
}

/// A list of integers.
fn ints(item: &Item) -> Option<Vec<i64>> {
    match item {
        Item::List(v) => v
            .iter()
            .map(|x| match x {
                Item::Int(i) => Some(*i),
                Item::List(_) => None,
            })
            .collect(),
        Item::Int(_) => None,
    }
}

/// Three integers.
fn int3(item: &Item) -> Option<[i64; 3]> {
    match ints(item)?.as_slice() {
        [a, b, c] => Some([*a, *b, *c]),
        _ => None,
    }
}

/// An index coordinate: AMReX stores `int`s.
fn coord_ok(x: i64) -> bool {
    i32::try_from(x).is_ok()
}

/// Points along each axis and in all of `bx`, if the box is valid (`lo ≤ hi`, coordinates
/// within AMReX's `int`) and its point count fits in memory.
fn box_points(bx: &IndexBox) -> Option<([usize; 3], usize)> {
    let mut shape = [0_usize; 3];
    for (n, (&lo, &hi)) in shape.iter_mut().zip(bx.lo.iter().zip(&bx.hi)) {
        if !coord_ok(lo) || !coord_ok(hi) || hi < lo {
            return None;
        }
        *n = usize::try_from(hi - lo + 1).ok()?;
    }
    let n = shape[0].checked_mul(shape[1])?.checked_mul(shape[2])?;
    Some((shape, n))
}

/// A cell-centred box from `((lo) (hi) (type))`.
fn index_box(item: &Item) -> std::result::Result<IndexBox, String> {
    let parts = match item {
        Item::List(p) => p.as_slice(),
        Item::Int(_) => &[],
    };
    let [lo, hi, ty] = parts else {
        return Err("a box should read ((lo) (hi) (type))".into());
    };
    let (Some(lo), Some(hi), Some(ty)) = (int3(lo), int3(hi), int3(ty)) else {
        return Err("a box should read ((lo) (hi) (type)) with 3 integers in each".into());
    };
    if ty != [0, 0, 0] {
        return Err(format!(
            "box type ({},{},{}) is not cell-centred (0,0,0): nodal and face data are not supported",
            ty[0], ty[1], ty[2]
        ));
    }
    let bx = IndexBox { lo, hi };
    if box_points(&bx).is_none() {
        return Err(format!(
            "box lo {lo:?}, hi {hi:?} is empty, outside AMReX's int range or too large"
        ));
    }
    Ok(bx)
}

/// A relative path without `..`, as the Header names a level's data.
fn relative_path_ok(p: &str) -> bool {
    !p.is_empty()
        && !p.contains('\\')
        && Path::new(p)
            .components()
            .all(|c| matches!(c, Component::Normal(_)))
}

/// A plain file name, as `Cell_H` names a data file.
fn file_name_ok(name: &str) -> bool {
    !name.is_empty()
        && name != "."
        && name != ".."
        && !name.contains(['/', '\\'])
        && !name.chars().any(char::is_control)
}

/// Parses the text of a plotfile's `Header` (see the [module documentation](self)).
///
/// # Errors
/// [`GrError::Format`] with the placeholder path `Header`, the line and what is wrong; among
/// others for a version other than [`VERSION`], a dimension other than 3, a coordinate system
/// other than Cartesian, nodal boxes and counts that disagree with the lines that follow.
pub fn parse_header(text: &str) -> Result<Header> {
    header(text).map_err(|f| f.at(Path::new("Header"), None))
}

fn header(text: &str) -> Parse<Header> {
    let mut ls = Lines::new(text);
    let version = ls.next("the version")?;
    if version != VERSION {
        return Err(ls.fail(format!(
            "version '{}' is not {VERSION}, the plotfile version this reader knows",
            clip(version)
        )));
    }
    let nvars: usize = ls.one("number of variables")?;
    let mut vars: Vec<String> = Vec::new();
    for _ in 0..nvars {
        let name = ls.next("a variable name")?;
        if name.is_empty() {
            return Err(ls.fail("empty variable name"));
        }
        if vars.iter().any(|v| v == name) {
            let mut f = ls.fail("variable named twice");
            f.var = Some(name.to_string());
            return Err(f);
        }
        vars.push(name.to_string());
    }
    let dim: i64 = ls.one("number of dimensions")?;
    if dim != 3 {
        return Err(ls.fail(format!(
            "{dim} dimensions: only 3-dimensional plotfiles are supported"
        )));
    }
    let time: f64 = ls.one("time")?;
    if !time.is_finite() {
        return Err(ls.fail(format!("time {time} is not finite")));
    }
    let finest: usize = ls.one("finest level")?;
    let n_levels = finest
        .checked_add(1)
        .ok_or_else(|| ls.fail("finest level too large"))?;
    let prob_lo = ls.three("prob_lo")?;
    let prob_hi = ls.three("prob_hi")?;
    let ref_ratios = ls
        .many::<i64>(finest, "refinement ratios")?
        .into_iter()
        .map(|r| {
            usize::try_from(r)
                .ok()
                .filter(|&r| r >= 1 && coord_ok(r as i64))
        })
        .collect::<Option<Vec<usize>>>()
        .ok_or_else(|| ls.fail("a refinement ratio is not a positive integer"))?;
    let line = ls.next("the domain boxes")?;
    let domains = items(line)
        .map_err(|m| ls.fail(m))?
        .iter()
        .map(index_box)
        .collect::<std::result::Result<Vec<_>, String>>()
        .map_err(|m| ls.fail(format!("domain: {m}")))?;
    if domains.len() != n_levels {
        return Err(ls.fail(format!(
            "{} domain boxes for {n_levels} levels",
            domains.len()
        )));
    }
    let steps: Vec<u64> = ls.many(n_levels, "level steps")?;
    let mut dxs = Vec::new();
    for l in 0..n_levels {
        let dx = ls.three("grid spacing").map_err(|f| f.level(l))?;
        if dx.iter().any(|&d| d <= 0.0) {
            return Err(ls
                .fail(format!("grid spacing {dx:?} is not positive"))
                .level(l));
        }
        dxs.push(dx);
    }
    let coord: i64 = ls.one("coordinate system")?;
    if coord != 0 {
        return Err(ls.fail(format!(
            "coordinate system {coord} is not Cartesian (0): only Cartesian plotfiles are supported"
        )));
    }
    let _bwidth: i64 = ls.one("boundary width")?;
    let mut levels = Vec::new();
    for (l, ((domain, step), dx)) in domains.into_iter().zip(steps).zip(dxs).enumerate() {
        levels.push(level_header(&mut ls, l, domain, step, dx).map_err(|f| f.level(l))?);
    }
    Ok(Header {
        vars,
        time,
        prob_lo,
        prob_hi,
        ref_ratios,
        levels,
    })
}

/// The block of level `l` in the Header: `level nboxes time`, the step, the boxes' extents
/// and the path of the data.
fn level_header(
    ls: &mut Lines<'_>,
    l: usize,
    domain: IndexBox,
    step: u64,
    dx: [f64; 3],
) -> Parse<LevelHeader> {
    let line = ls.next("'level nboxes time'")?;
    let t: Vec<&str> = line.split_whitespace().collect();
    let [lev, nboxes, ltime] = t.as_slice() else {
        return Err(ls.fail(format!(
            "expected 'level nboxes time' for level {l}, found '{}'",
            clip(line)
        )));
    };
    let lev: usize = num(lev, "level number").map_err(|m| ls.fail(m))?;
    if lev != l {
        return Err(ls.fail(format!("level {lev} where level {l} should be")));
    }
    let nboxes: usize = num(nboxes, "box count").map_err(|m| ls.fail(m))?;
    let ltime: f64 = num(ltime, "level time").map_err(|m| ls.fail(m))?;
    if !ltime.is_finite() {
        return Err(ls.fail(format!("time {ltime} of level {l} is not finite")));
    }
    let lstep: u64 = ls.one("level step")?;
    if lstep != step {
        return Err(ls.fail(format!(
            "step {lstep} of level {l} disagrees with the level steps line ({step})"
        )));
    }
    let mut boxes = Vec::new();
    for b in 0..nboxes {
        let mut ext = [[0.0; 2]; 3];
        for e in &mut ext {
            let v = ls.many::<f64>(2, "'lo hi' of a box").map_err(|mut f| {
                f.what += &format!(" (the level has {nboxes} boxes, 3 such lines each)");
                f.patch(b)
            })?;
            if !(v[0].is_finite() && v[1].is_finite()) {
                return Err(ls.fail("box extent is not finite").patch(b));
            }
            *e = [v[0], v[1]];
        }
        boxes.push(ext);
    }
    let cell_path = ls.next("the path of the level's data")?;
    if !relative_path_ok(cell_path) {
        return Err(ls.fail(format!(
            "'{}' is not a relative path inside the plotfile (such as Level_{l}/Cell)",
            clip(cell_path)
        )));
    }
    Ok(LevelHeader {
        domain,
        step,
        dx,
        time: ltime,
        boxes,
        cell_path: cell_path.to_string(),
    })
}

/// Parses the text of a level's `Cell_H` (a VisMF header, version 1; see the
/// [module documentation](self)).
///
/// # Errors
/// [`GrError::Format`] with the placeholder path `Cell_H`, the line, the box where it
/// concerns one, and what is wrong; among others for another VisMF version (2 to 4 have no
/// FAB headers), nodal boxes, a FAB count other than the box count, min/max tables of another
/// shape, and data file names that are not plain file names.
pub fn parse_cell_h(text: &str) -> Result<CellHeader> {
    cell_h(text).map_err(|f| f.at(Path::new("Cell_H"), None))
}

fn cell_h(text: &str) -> Parse<CellHeader> {
    let mut ls = Lines::new(text);
    let version: i64 = ls.one("VisMF version")?;
    if version != 1 {
        return Err(ls.fail(format!(
            "VisMF version {version}: only version 1 (a header line in front of each FAB) is supported"
        )));
    }
    let how: i64 = ls.one("how it was written")?;
    if how != 0 && how != 1 {
        return Err(ls.fail(format!("'how' is {how}, expected 0 or 1")));
    }
    let ncomp: usize = ls.one("number of components")?;
    let line = ls.next("the ghost width")?;
    let g = match items(line).map_err(|m| ls.fail(m))?.as_slice() {
        [Item::Int(g)] => Some([*g; 3]),
        [list] => int3(list),
        _ => None,
    };
    let nghost = g
        .and_then(|g| {
            let u = g.map(|x| usize::try_from(x).ok().filter(|&x| coord_ok(x as i64)));
            Some([u[0]?, u[1]?, u[2]?])
        })
        .ok_or_else(|| ls.fail(format!("ghost width '{}' is not valid", clip(line))))?;
    let line = ls.next("'(nboxes 0' of the box array")?;
    let t: Vec<&str> = line
        .strip_prefix('(')
        .map(|r| r.split_whitespace().collect())
        .unwrap_or_default();
    let [n, hash] = t.as_slice() else {
        return Err(ls.fail(format!(
            "expected '(nboxes 0' opening the box array, found '{}'",
            clip(line)
        )));
    };
    let n: usize = num(n, "box count").map_err(|m| ls.fail(m))?;
    let _hash: i64 = num(hash, "box array hash").map_err(|m| ls.fail(m))?;
    let mut boxes = Vec::new();
    for b in 0..n {
        let line = ls.next("a box").map_err(|f| f.patch(b))?;
        let bx = match items(line).map_err(|m| ls.fail(m).patch(b))?.as_slice() {
            [item] => index_box(item).map_err(|m| ls.fail(m).patch(b))?,
            _ => return Err(ls.fail("expected one box ((lo) (hi) (type))").patch(b)),
        };
        boxes.push(bx);
    }
    if ls.next("')' closing the box array")? != ")" {
        return Err(ls.fail(format!("expected ')' closing the box array of {n} boxes")));
    }
    let Some(line) = ls.next_nonblank() else {
        return Err(ls.fail("the file ends where the FAB count should be"));
    };
    let nfabs: usize = num(line, "FAB count").map_err(|m| ls.fail(m))?;
    if nfabs != n {
        return Err(ls.fail(format!("{nfabs} FABs for {n} boxes")));
    }
    let mut fabs = Vec::new();
    for b in 0..n {
        let line = ls
            .next("'FabOnDisk: file offset'")
            .map_err(|f| f.patch(b))?;
        let t: Vec<&str> = line.split_whitespace().collect();
        let ["FabOnDisk:", file, offset] = t.as_slice() else {
            return Err(ls
                .fail(format!(
                    "expected 'FabOnDisk: file offset', found '{}'",
                    clip(line)
                ))
                .patch(b));
        };
        if !file_name_ok(file) {
            return Err(ls
                .fail(format!("'{}' is not a plain file name", clip(file)))
                .patch(b));
        }
        let offset: u64 = num(offset, "offset").map_err(|m| ls.fail(m).patch(b))?;
        fabs.push(FabOnDisk {
            file: (*file).to_string(),
            offset,
        });
    }
    let (min, max) = match ls.next_nonblank() {
        None => (Vec::new(), Vec::new()),
        Some(line) => {
            let min = min_max(&mut ls, line, n, ncomp, "min")?;
            let Some(line) = ls.next_nonblank() else {
                return Err(ls.fail("the file ends where the max table should be"));
            };
            let max = min_max(&mut ls, line, n, ncomp, "max")?;
            (min, max)
        }
    };
    Ok(CellHeader {
        ncomp,
        nghost,
        boxes,
        fabs,
        min,
        max,
    })
}

/// A min or max table: `head` is its `nfabs,ncomp` line, a line of `ncomp` comma-terminated
/// values per FAB follows.
fn min_max(
    ls: &mut Lines<'_>,
    head: &str,
    n: usize,
    ncomp: usize,
    which: &str,
) -> Parse<Vec<Vec<f64>>> {
    let dims: Vec<&str> = head.split(',').map(str::trim).collect();
    let [rows, cols] = dims.as_slice() else {
        return Err(ls.fail(format!(
            "expected 'nfabs,ncomp' opening the {which} table, found '{}'",
            clip(head)
        )));
    };
    let rows: usize = num(rows, "FAB count").map_err(|m| ls.fail(m))?;
    let cols: usize = num(cols, "component count").map_err(|m| ls.fail(m))?;
    if rows != n || cols != ncomp {
        return Err(ls.fail(format!(
            "the {which} table is {rows} x {cols}, expected {n} FABs x {ncomp} components"
        )));
    }
    let mut table = Vec::new();
    for b in 0..n {
        let line = ls
            .next(&format!("a line of the {which} table"))
            .map_err(|f| f.patch(b))?;
        let body = line.strip_suffix(',').unwrap_or(line).trim();
        let row = if body.is_empty() {
            Vec::new()
        } else {
            body.split(',')
                .map(|t| num::<f64>(t.trim(), &format!("{which} value")))
                .collect::<std::result::Result<Vec<f64>, String>>()
                .map_err(|m| ls.fail(m).patch(b))?
        };
        if row.len() != ncomp {
            return Err(ls
                .fail(format!(
                    "{} {which} values, expected {ncomp} (one per component)",
                    row.len()
                ))
                .patch(b));
        }
        table.push(row);
    }
    Ok(table)
}

/// Parses the header line of a FAB at the start of `bytes` (the bytes of a `Cell_D` file
/// from the FAB's offset on; only the first line is read).
///
/// # Errors
/// [`GrError::Format`] with the placeholder path `FAB header` and what is wrong: no newline
/// within 4096 bytes, not text, not `FAB ` (AMReX's 8-bit and ASCII FABs are not supported), a
/// floating-point format other than IEEE double or single, a byte order other than big- or
/// little-endian, a nodal box.
pub fn parse_fab_header(bytes: &[u8]) -> Result<FabHeader> {
    fab_header(bytes).map_err(|m| Fail::new(m).at(Path::new("FAB header"), None))
}

fn fab_header(bytes: &[u8]) -> std::result::Result<FabHeader, String> {
    let head = &bytes[..bytes.len().min(MAX_FAB_HEADER)];
    let Some(end) = head.iter().position(|&c| c == b'\n') else {
        return Err(format!(
            "no end of line in the first {} bytes: not a FAB header (is the offset right?)",
            head.len()
        ));
    };
    let line = std::str::from_utf8(&head[..end])
        .map_err(|_| "the FAB header is not text (is the offset right?)".to_string())?
        .trim_end();
    if line.starts_with("FAB:") {
        return Err("8-bit and ASCII FABs ('FAB:') are not supported, only binary ones".into());
    }
    let Some(rest) = line.strip_prefix("FAB ") else {
        return Err(format!(
            "'{}' does not start with 'FAB ' (is the offset right?)",
            clip(line)
        ));
    };
    let it = items(rest)?;
    let [rd, bx, Item::Int(ncomp)] = it.as_slice() else {
        return Err("expected 'FAB (format,order)((lo) (hi) (type)) ncomp'".into());
    };
    let format = real_format(rd)?;
    let bx = index_box(bx)?;
    let ncomp = usize::try_from(*ncomp).map_err(|_| format!("component count {ncomp}"))?;
    Ok(FabHeader {
        format,
        bx,
        ncomp,
        len: end + 1,
    })
}

/// The floating-point format from AMReX's `RealDescriptor`,
/// `((n, (format…)),(m, (order…)))`.
fn real_format(rd: &Item) -> std::result::Result<RealFormat, String> {
    let bad =
        || "expected the real format '((8, (64 11 52 0 1 12 0 1023)),(8, (8 7 6 5 4 3 2 1)))'";
    let Item::List(parts) = rd else {
        return Err(bad().into());
    };
    let [Item::List(f), Item::List(o)] = parts.as_slice() else {
        return Err(bad().into());
    };
    let (Some((nf, fmt)), Some((no, ord))) = (counted(f), counted(o)) else {
        return Err(bad().into());
    };
    if usize::try_from(nf).ok() != Some(fmt.len()) || usize::try_from(no).ok() != Some(ord.len()) {
        return Err("the real format's counts disagree with its lists".into());
    }
    let bytes = if fmt == IEEE_DOUBLE {
        8
    } else if fmt == IEEE_FLOAT {
        4
    } else {
        return Err(format!(
            "floating-point format {fmt:?} is neither IEEE double {IEEE_DOUBLE:?} nor single {IEEE_FLOAT:?}"
        ));
    };
    let up = (1..=bytes as i64).collect::<Vec<_>>();
    let down = (1..=bytes as i64).rev().collect::<Vec<_>>();
    let little_endian = if ord == down {
        true
    } else if ord == up {
        false
    } else {
        return Err(format!(
            "byte order {ord:?} is neither little-endian {down:?} nor big-endian {up:?} for {bytes}-byte values"
        ));
    };
    Ok(RealFormat {
        bytes,
        little_endian,
    })
}

/// `(n, (list…))`.
fn counted(v: &[Item]) -> Option<(i64, Vec<i64>)> {
    match v {
        [Item::Int(n), list] => Some((*n, ints(list)?)),
        _ => None,
    }
}

// ---------------------------------------------------------------------------------------
// Reading
// ---------------------------------------------------------------------------------------

/// A [`GrError::Format`] for a file.
fn format_err(
    path: &Path,
    level: Option<usize>,
    patch: Option<usize>,
    what: impl Into<String>,
) -> GrError {
    GrError::Format {
        path: path.to_path_buf(),
        level: level.map(index_u32),
        patch: patch.map(index_u32),
        var: None,
        what: what.into(),
    }
}

/// The text of a header file.
fn read_text(path: &Path, level: Option<usize>) -> Result<String> {
    fs::read_to_string(path).map_err(|e| {
        let hint = match (e.kind(), level) {
            (io::ErrorKind::NotFound, Some(l)) => {
                format!(" (is the folder of level {l} missing?)")
            }
            (io::ErrorKind::NotFound, None) => " (is this a plotfile folder?)".into(),
            _ => String::new(),
        };
        format_err(path, level, None, format!("cannot read it: {e}{hint}"))
    })
}

/// Reads and parses a plotfile's `Header`, without any data.
///
/// # Errors
/// [`GrError::Format`] naming `dir/Header` if it cannot be read or parsed
/// (see [`parse_header`]).
pub fn read_header(dir: &Path) -> Result<Header> {
    let path = dir.join("Header");
    let text = read_text(&path, None)?;
    header(&text).map_err(|f| f.at(&path, None))
}

/// Reads all levels of the plotfile in `dir`.
///
/// # Errors
/// As [`read_levels`].
pub fn read(dir: &Path) -> Result<Hierarchy> {
    let h = read_header(dir)?;
    let all: Vec<usize> = (0..h.levels.len()).collect();
    levels_of(dir, h, &all, None)
}

/// Reads the levels `levels` (strictly increasing indices, coarsest first) of the plotfile in
/// `dir`. The refinement ratios of the result are those between the levels read (products of
/// the file's ratios where levels are skipped).
///
/// # Errors
/// * [`GrError::InvalidParameter`] if `levels` is empty, not strictly increasing or names a
///   level the plotfile does not have;
/// * [`GrError::Format`] naming the file, level, box and variable, where known, if a file
///   cannot be read or disagrees with the format or with another file: a missing level
///   folder or data file, a box count in `Cell_H` other than the Header's, a component count
///   other than the number of variables, a FAB whose box or component count disagrees with
///   `Cell_H`, a truncated FAB, a Header box that is not the `Cell_H` box, a grid spacing that
///   differs between axes, a domain that does not start at index 0.
pub fn read_levels(dir: &Path, levels: &[usize]) -> Result<Hierarchy> {
    let h = read_header(dir)?;
    levels_of(dir, h, levels, None)
}

/// [`read_levels`] of the patches that meet one of the index boxes `cover` only (in the
/// index space of each level read; the FAB data of the others is not read): a rank's part
/// of a file whose whole would not fit one node. A level can then have no patch.
///
/// # Errors
/// As [`read_levels`].
pub fn read_levels_covering(dir: &Path, levels: &[usize], cover: &[IndexBox]) -> Result<Hierarchy> {
    let h = read_header(dir)?;
    levels_of(dir, h, levels, Some(cover))
}

/// The hierarchy of the levels `sel` of the plotfile in `dir` with Header `h`: of the
/// patches that meet one of `cover` if given.
fn levels_of(
    dir: &Path,
    h: Header,
    sel: &[usize],
    cover: Option<&[IndexBox]>,
) -> Result<Hierarchy> {
    let n = h.levels.len();
    if sel.is_empty() || sel.windows(2).any(|w| w[0] >= w[1]) || sel.iter().any(|&l| l >= n) {
        return Err(GrError::InvalidParameter {
            name: format!("levels to read from {}", dir.display()),
            why: format!(
                "{sel:?} should be strictly increasing level numbers below {n} (the plotfile has {n} levels)"
            ),
        });
    }
    let header_path = dir.join("Header");
    let mut ref_ratios = Vec::new();
    for w in sel.windows(2) {
        let r = h.ref_ratios[w[0]..w[1]]
            .iter()
            .try_fold(1_usize, |a, &r| a.checked_mul(r))
            .ok_or_else(|| {
                format_err(&header_path, Some(w[1]), None, "refinement ratio too large")
            })?;
        ref_ratios.push(r);
    }
    let mut levels = Vec::new();
    for &l in sel {
        let lh = &h.levels[l];
        let dx = lh.dx[0];
        if lh.dx.iter().any(|&d| (d - dx).abs() > 1e-12 * dx) {
            return Err(format_err(
                &header_path,
                Some(l),
                None,
                format!(
                    "grid spacing {:?} differs between axes; the data model has one dx per level",
                    lh.dx
                ),
            ));
        }
        if lh.domain.lo != [0; 3] {
            return Err(format_err(
                &header_path,
                Some(l),
                None,
                format!(
                    "the domain starts at index {:?}, not 0: AMReX places index i at prob_lo + (i - domain_lo + 1/2) dx, the data model at prob_lo + (i + 1/2) dx, so such plotfiles are not supported",
                    lh.domain.lo
                ),
            ));
        }
        levels.push(read_level(dir, &h, l, dx, cover)?);
    }
    Ok(Hierarchy {
        vars: h.vars,
        time: h.time,
        prob_lo: h.prob_lo,
        prob_hi: h.prob_hi,
        centering: Centering::Cell,
        ref_ratios,
        levels,
    })
}

/// Reads level `l` of the plotfile in `dir` with Header `h`: the patches that meet one of
/// `cover` if given.
fn read_level(
    dir: &Path,
    h: &Header,
    l: usize,
    dx: f64,
    cover: Option<&[IndexBox]>,
) -> Result<Level> {
    let lh = &h.levels[l];
    let cell_h_path = dir.join(format!("{}_H", lh.cell_path));
    let text = read_text(&cell_h_path, Some(l))?;
    let ch = cell_h(&text).map_err(|f| f.at(&cell_h_path, Some(l)))?;
    if ch.boxes.len() != lh.boxes.len() {
        return Err(format_err(
            &cell_h_path,
            Some(l),
            None,
            format!(
                "{} boxes, but the Header ({}) gives level {l} {} boxes",
                ch.boxes.len(),
                dir.join("Header").display(),
                lh.boxes.len()
            ),
        ));
    }
    if ch.ncomp != h.vars.len() {
        return Err(format_err(
            &cell_h_path,
            Some(l),
            None,
            format!(
                "{} components, but the Header names {} variables",
                ch.ncomp,
                h.vars.len()
            ),
        ));
    }
    for (b, (bx, ext)) in ch.boxes.iter().zip(&lh.boxes).enumerate() {
        for (d, ext) in ext.iter().enumerate() {
            let x = |i: i64| h.prob_lo[d] + (i - lh.domain.lo[d]) as f64 * lh.dx[d];
            let want = [x(bx.lo[d]), x(bx.hi[d] + 1)];
            let tol = 1e-3 * lh.dx[d];
            if (0..2).any(|s| (ext[s] - want[s]).abs() > tol + 1e-12 * want[s].abs()) {
                return Err(format_err(
                    &dir.join("Header"),
                    Some(l),
                    Some(b),
                    format!(
                        "physical extent {:?} along axis {d} is not that of box {bx} of {} ({want:?})",
                        ext,
                        cell_h_path.display()
                    ),
                ));
            }
        }
    }
    let level_dir = cell_h_path.parent().unwrap_or(dir);
    let wanted: Vec<usize> = (0..ch.boxes.len())
        .filter(|&b| cover.is_none_or(|c| c.iter().any(|x| x.intersect(&ch.boxes[b]).is_some())))
        .collect();
    let patches: Vec<Result<Patch>> = wanted
        .into_par_iter()
        .map(|b| {
            let path = level_dir.join(&ch.fabs[b].file);
            read_fab(&path, ch.fabs[b].offset, ch.boxes[b], ch.nghost, &h.vars).map_err(|e| match e
            {
                GrError::Format {
                    path,
                    patch: None,
                    var,
                    what,
                    ..
                } => GrError::Format {
                    path,
                    level: Some(index_u32(l)),
                    patch: Some(index_u32(b)),
                    var,
                    what,
                },
                e => e,
            })
        })
        .collect();
    Ok(Level {
        dx,
        domain: lh.domain,
        step: lh.step,
        patches: patches.into_iter().collect::<Result<Vec<_>>>()?,
    })
}

/// Reads the FAB at `offset` of the file `path`: the values of `vars` over `valid` grown by
/// `nghost` (of which the valid part is kept). Errors name the file, the variable where
/// known, but not the level or box (the caller adds them).
fn read_fab(
    path: &Path,
    offset: u64,
    valid: IndexBox,
    nghost: [usize; 3],
    vars: &[String],
) -> Result<Patch> {
    let err = |what: String| format_err(path, None, None, what);
    let ncomp = vars.len();
    let grown = IndexBox {
        lo: std::array::from_fn(|d| valid.lo[d] - nghost[d] as i64),
        hi: std::array::from_fn(|d| valid.hi[d] + nghost[d] as i64),
    };
    let mut file = File::open(path).map_err(|e| err(format!("cannot open it: {e}")))?;
    let len = file
        .metadata()
        .map_err(|e| err(format!("cannot read it: {e}")))?
        .len();
    if offset >= len {
        return Err(err(format!(
            "truncated: the FAB of box {valid} should start at offset {offset}, the file has {len} bytes"
        )));
    }
    let mut head = Vec::new();
    file.seek(SeekFrom::Start(offset))
        .and_then(|_| {
            (&mut file)
                .take(MAX_FAB_HEADER as u64)
                .read_to_end(&mut head)
        })
        .map_err(|e| err(format!("cannot read it: {e}")))?;
    if head.len() < MAX_FAB_HEADER && !head.contains(&b'\n') {
        return Err(err(format!(
            "truncated: the file ends inside the header line of the FAB at offset {offset}"
        )));
    }
    let fh = fab_header(&head).map_err(|m| err(format!("FAB at offset {offset}: {m}")))?;
    if fh.bx != grown {
        let ghosts = if nghost == [0; 3] {
            String::new()
        } else {
            format!(" grown by the ghost width {nghost:?}, {grown}")
        };
        return Err(err(format!(
            "the FAB at offset {offset} covers {}, but Cell_H gives box {valid}{ghosts}",
            fh.bx
        )));
    }
    if fh.ncomp != ncomp {
        return Err(err(format!(
            "the FAB at offset {offset} has {} components, but the plotfile has {ncomp} variables",
            fh.ncomp
        )));
    }
    let b = fh.format.bytes;
    let (Some((gshape, gpts)), Some((shape, _))) = (box_points(&grown), box_points(&valid)) else {
        return Err(err(format!("box {grown} is too large")));
    };
    let comp_bytes = gpts.checked_mul(b);
    let need = comp_bytes.and_then(|c| c.checked_mul(ncomp));
    let start = offset + fh.len as u64;
    let avail = len.saturating_sub(start);
    let (Some(comp_bytes), Some(need)) = (comp_bytes, need) else {
        return Err(err(format!("box {grown} is too large")));
    };
    if (need as u64) > avail {
        let c = usize::try_from(avail).unwrap_or(usize::MAX) / comp_bytes.max(1);
        return Err(GrError::Format {
            path: path.to_path_buf(),
            level: None,
            patch: None,
            var: vars.get(c).cloned(),
            what: format!(
                "truncated FAB at offset {offset}: box {grown} x {ncomp} components x {b} bytes needs {need} bytes after its header, the file has {avail}"
            ),
        });
    }
    let mut raw = vec![0_u8; need];
    file.seek(SeekFrom::Start(start))
        .and_then(|_| file.read_exact(&mut raw))
        .map_err(|e| err(format!("cannot read the FAB at offset {offset}: {e}")))?;

    let [nx, ny, nz] = shape;
    let npts = nx * ny * nz;
    let mut data = vec![0.0_f64; ncomp * npts];
    let sx = 1;
    let sy = gshape[0];
    let sz = gshape[0] * gshape[1];
    let base = nghost[0] * sx + nghost[1] * sy + nghost[2] * sz;
    if npts > 0 {
        data.par_chunks_mut(npts)
            .zip(raw.par_chunks(comp_bytes.max(1)))
            .for_each(|(out, bytes)| {
                let vals = decode(bytes, fh.format);
                transpose(shape, [sx, sy, sz], base, |o, q| out[o] = vals[q]);
            });
    }
    let data = Array4::from_shape_vec((ncomp, nx, ny, nz), data)
        .map_err(|e| err(format!("box {valid}: {e}")))?;
    Ok(Patch { bx: valid, data })
}

/// The values of `bytes` in `format`, as `f64`.
fn decode(bytes: &[u8], format: RealFormat) -> Vec<f64> {
    fn arr<const N: usize>(c: &[u8]) -> [u8; N] {
        let mut a = [0_u8; N];
        a.copy_from_slice(c);
        a
    }
    match (format.bytes, format.little_endian) {
        (8, true) => bytes
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(arr(c)))
            .collect(),
        (8, false) => bytes
            .chunks_exact(8)
            .map(|c| f64::from_be_bytes(arr(c)))
            .collect(),
        (_, true) => bytes
            .chunks_exact(4)
            .map(|c| f64::from(f32::from_le_bytes(arr(c))))
            .collect(),
        (_, false) => bytes
            .chunks_exact(4)
            .map(|c| f64::from(f32::from_be_bytes(arr(c))))
            .collect(),
    }
}

/// Visits every point of a box of `shape` (x, y, z) as `f(o, q)`: `o` is its index with z
/// fastest (the layout of [`Patch::data`]), `q = base + i·sx + j·sy + k·sz` its index on the
/// FAB side. The points are visited in tiles of [`TILE`]³ so that both sides stay in cache.
fn transpose(shape: [usize; 3], stride: [usize; 3], base: usize, mut f: impl FnMut(usize, usize)) {
    let [nx, ny, nz] = shape;
    let [sx, sy, sz] = stride;
    for i0 in (0..nx).step_by(TILE) {
        for j0 in (0..ny).step_by(TILE) {
            for k0 in (0..nz).step_by(TILE) {
                for i in i0..(i0 + TILE).min(nx) {
                    for j in j0..(j0 + TILE).min(ny) {
                        let o = (i * ny + j) * nz;
                        let q = base + i * sx + j * sy;
                        for k in k0..(k0 + TILE).min(nz) {
                            f(o + k, q + k * sz);
                        }
                    }
                }
            }
        }
    }
}

// ---------------------------------------------------------------------------------------
// Writing
// ---------------------------------------------------------------------------------------

/// A number as AMReX's readers (C++ streams) and Python read it back exactly: the shortest
/// decimal that round-trips.
fn real(x: f64) -> String {
    if x == 0.0 || (1e-4..1e16).contains(&x.abs()) {
        format!("{x}")
    } else {
        format!("{x:e}")
    }
}

/// A number as AMReX writes the min and max of `Cell_H`: scientific with 17 digits after the
/// point and a two-digit exponent (`4.57008963230269225e-02`), `nan`, `inf` or `-inf`.
fn sci(x: f64) -> String {
    if x.is_nan() {
        return "nan".into();
    }
    if x.is_infinite() {
        return if x > 0.0 { "inf".into() } else { "-inf".into() };
    }
    let s = format!("{x:.17e}");
    match s.split_once('e') {
        Some((m, e)) => {
            let (sign, digits) = match e.strip_prefix('-') {
                Some(d) => ('-', d),
                None => ('+', e),
            };
            format!("{m}e{sign}{digits:0>2}")
        }
        None => s,
    }
}

/// `((lo) (hi) (0,0,0))`.
fn box_text(b: &IndexBox) -> String {
    let [a, c, e] = b.lo;
    let [x, y, z] = b.hi;
    format!("(({a},{c},{e}) ({x},{y},{z}) (0,0,0))")
}

/// Checks that `h` can be written as a plotfile at `dir`.
fn check_writable(dir: &Path, h: &Hierarchy) -> Result<()> {
    let bad = |level: Option<usize>, patch: Option<usize>, var: Option<&str>, what: String| {
        GrError::Format {
            path: dir.to_path_buf(),
            level: level.map(index_u32),
            patch: patch.map(index_u32),
            var: var.map(str::to_string),
            what: format!("cannot be written as a plotfile: {what}"),
        }
    };
    if h.centering != Centering::Cell {
        return Err(bad(
            None,
            None,
            None,
            "the data is vertex-centred; plotfiles here hold cell-centred data".into(),
        ));
    }
    if h.levels.is_empty() {
        return Err(bad(None, None, None, "there are no levels".into()));
    }
    if h.vars.is_empty() {
        return Err(bad(None, None, None, "there are no variables".into()));
    }
    for v in &h.vars {
        if v.is_empty() || v.chars().any(|c| c.is_whitespace() || c.is_control()) {
            return Err(bad(
                None,
                None,
                Some(v),
                "a variable name must be non-empty, without blanks or control characters".into(),
            ));
        }
    }
    let finite = h.time.is_finite() && h.prob_lo.iter().chain(&h.prob_hi).all(|x| x.is_finite());
    if !finite {
        return Err(bad(
            None,
            None,
            None,
            format!(
                "time {} and prob_lo {:?}, prob_hi {:?} must be finite",
                h.time, h.prob_lo, h.prob_hi
            ),
        ));
    }
    if let Some(r) = h.ref_ratios.iter().find(|&&r| r < 1 || !coord_ok(r as i64)) {
        return Err(bad(None, None, None, format!("refinement ratio {r}")));
    }
    for (l, level) in h.levels.iter().enumerate() {
        if !(level.dx.is_finite() && level.dx > 0.0) {
            return Err(bad(
                Some(l),
                None,
                None,
                format!("grid spacing {}", level.dx),
            ));
        }
        if level.domain.lo != [0; 3] {
            return Err(bad(
                Some(l),
                None,
                None,
                format!(
                    "the domain starts at index {:?}, not 0 (AMReX would place the data elsewhere)",
                    level.domain.lo
                ),
            ));
        }
        if box_points(&level.domain).is_none() {
            return Err(bad(
                Some(l),
                None,
                None,
                format!(
                    "domain lo {:?}, hi {:?} is empty or outside AMReX's int range",
                    level.domain.lo, level.domain.hi
                ),
            ));
        }
        for (b, p) in level.patches.iter().enumerate() {
            if box_points(&p.bx).is_none() {
                return Err(bad(
                    Some(l),
                    Some(b),
                    None,
                    format!(
                        "box lo {:?}, hi {:?} is empty or outside AMReX's int range",
                        p.bx.lo, p.bx.hi
                    ),
                ));
            }
        }
    }
    h.check()
}

/// Writes `h` as an AMReX plotfile (`HyperCLaw-V1.1`) in the folder `dir`: `Header`, and for
/// each level `Level_N/Cell_H` (with the min and max of each box and variable) and
/// `Level_N/Cell_D_00000` (its FABs, `f64` little-endian), variables in the order of
/// `h.vars`.
///
/// The plotfile is written into a temporary folder beside `dir`, flushed to disk and then
/// renamed to `dir`. An existing plotfile at `dir` (a folder with a `Header`, or an empty
/// folder) is replaced: it is first renamed aside, so for an instant `dir` does not exist,
/// and removed once the new one is in place; anything else at `dir` is left alone and is an
/// error.
///
/// # Errors
/// * [`GrError::Format`] naming `dir` if `h` cannot be written as a plotfile: vertex-centred
///   data, no levels or variables, a variable name with blanks, non-finite time or geometry,
///   a grid spacing that is not positive, a domain that does not start at index 0, boxes
///   outside AMReX's `int` range; or if `dir`
///   exists and is not a plotfile;
/// * [`GrError::Shape`] or [`GrError::InvalidParameter`] from [`Hierarchy::check`];
/// * [`GrError::Io`] naming the file that could not be written.
pub fn write(dir: &Path, h: &Hierarchy) -> Result<()> {
    check_writable(dir, h)?;
    let (tmp, exists) = begin(dir, h.levels.len())?;
    let guard = RemoveDirOnDrop(Some(tmp.clone()));
    let fabs = write_fabs(&tmp, h, "Cell_D_00000")?;
    let boxes: Vec<Vec<IndexBox>> = h
        .levels
        .iter()
        .map(|l| l.patches.iter().map(|p| p.bx).collect())
        .collect();
    write_headers(&tmp, h, &boxes, &fabs)?;
    commit(dir, &tmp, exists, guard)
}

/// [`write()`] from the ranks of `comm`, as AMReX codes write in parallel: each rank's
/// hierarchy `local` holds its own patches (the same levels, variables and geometry on every
/// rank), each rank writes them to its own FAB file `Level_N/Cell_D_RRRRR`, and rank 0 writes
/// the `Header` and the `Cell_H` files listing every rank's patches in rank order, then
/// renames the folder into place. Collective; with one rank it is [`write()`].
///
/// # Errors
/// As [`write()`], of this rank's part; [`GrError::Parallel`] on the other ranks if rank 0
/// cannot start the plotfile.
pub fn write_distributed(dir: &Path, local: &Hierarchy, comm: &Comm) -> Result<()> {
    if !comm.is_parallel() {
        return write(dir, local);
    }
    let mut started = Ok((PathBuf::new(), false));
    if comm.is_root() {
        started = check_writable(dir, local).and_then(|()| begin(dir, local.levels.len()));
    }
    let tmp_text = match &started {
        Ok((tmp, _)) => tmp.to_string_lossy().into_owned(),
        Err(_) => String::new(),
    };
    let shared = comm.all_gather_bytes(tmp_text.as_bytes()).swap_remove(0);
    if shared.is_empty() {
        return Err(started.err().unwrap_or_else(|| GrError::Parallel {
            problem: format!("rank 0 could not start the plotfile {}", dir.display()),
            fix: "see rank 0's message".into(),
        }));
    }
    let tmp = PathBuf::from(String::from_utf8_lossy(&shared).into_owned());
    let guard = comm.is_root().then(|| RemoveDirOnDrop(Some(tmp.clone())));
    let fabs = write_fabs(&tmp, local, &format!("Cell_D_{:05}", comm.rank()))?;
    // Per level: the patch count, then per patch lo, hi, offset, mins, maxs.
    let ncomp = local.vars.len();
    let mut packed = Vec::new();
    for (level, entries) in local.levels.iter().zip(&fabs) {
        packed.push(level.patches.len() as f64);
        for (p, e) in level.patches.iter().zip(entries) {
            packed.extend(p.bx.lo.iter().chain(&p.bx.hi).map(|&v| v as f64));
            packed.push(e.offset as f64);
            packed.extend(e.min.iter().chain(&e.max));
        }
    }
    let parts = comm.all_gather(&packed);
    let (Some(guard), Ok((_, exists))) = (guard, started) else {
        comm.barrier();
        return Ok(());
    };
    let mut boxes = vec![Vec::new(); local.levels.len()];
    let mut all: Vec<Vec<FabEntry>> = (0..local.levels.len()).map(|_| Vec::new()).collect();
    for (rank, part) in parts.iter().enumerate() {
        let mut rest = &part[..];
        for l in 0..local.levels.len() {
            let Some((&n, tail)) = rest.split_first() else {
                break;
            };
            rest = tail;
            for _ in 0..n as usize {
                let (v, tail) = rest.split_at(7 + 2 * ncomp);
                rest = tail;
                let bx = IndexBox {
                    lo: [v[0], v[1], v[2]].map(|x| x as i64),
                    hi: [v[3], v[4], v[5]].map(|x| x as i64),
                };
                boxes[l].push(bx);
                all[l].push(FabEntry {
                    file: format!("Cell_D_{rank:05}"),
                    offset: v[6] as u64,
                    min: v[7..7 + ncomp].to_vec(),
                    max: v[7 + ncomp..].to_vec(),
                });
            }
        }
    }
    let done =
        write_headers(&tmp, local, &boxes, &all).and_then(|()| commit(dir, &tmp, exists, guard));
    comm.barrier();
    done
}

/// Checks what is at `dir` (nothing, or a plotfile to replace) and makes the temporary
/// folder beside it with a `Level_N` folder per level: its path, and whether `dir` exists.
fn begin(dir: &Path, levels: usize) -> Result<(PathBuf, bool)> {
    static COUNTER: AtomicU64 = AtomicU64::new(0);

    let Some(name) = dir.file_name() else {
        return Err(io_err(
            dir,
            io::Error::new(io::ErrorKind::InvalidInput, "not a folder path"),
        ));
    };
    let name = name.to_string_lossy();
    let parent = match dir.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    let exists = match fs::symlink_metadata(dir) {
        Ok(m) if m.is_dir() => {
            let is_plotfile = dir.join("Header").is_file()
                || fs::read_dir(dir)
                    .map_err(|e| io_err(dir, e))?
                    .next()
                    .is_none();
            if !is_plotfile {
                return Err(format_err(
                    dir,
                    None,
                    None,
                    "exists and is not a plotfile (no Header) nor empty: not replaced",
                ));
            }
            true
        }
        Ok(_) => {
            return Err(format_err(
                dir,
                None,
                None,
                "exists and is not a folder: not replaced",
            ))
        }
        Err(e) if e.kind() == io::ErrorKind::NotFound => false,
        Err(e) => return Err(io_err(dir, e)),
    };
    let tag = format!(
        "{}-{}",
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed)
    );
    let tmp = parent.join(format!(".{name}.tmp-{tag}"));
    fs::create_dir(&tmp).map_err(|e| io_err(&tmp, e))?;
    for l in 0..levels {
        let ldir = tmp.join(format!("Level_{l}"));
        if let Err(e) = fs::create_dir(&ldir) {
            let _ = fs::remove_dir_all(&tmp);
            return Err(io_err(&ldir, e));
        }
    }
    Ok((tmp, exists))
}

/// Flushes the temporary folder `tmp` and renames it to `dir` (replacing the plotfile there
/// if `exists`).
fn commit(dir: &Path, tmp: &Path, exists: bool, guard: RemoveDirOnDrop) -> Result<()> {
    for entry in fs::read_dir(tmp).map_err(|e| io_err(tmp, e))? {
        let path = entry.map_err(|e| io_err(tmp, e))?.path();
        if path.is_dir() {
            sync_dir(&path)?;
        }
    }
    sync_dir(tmp)?;
    let parent = tmp.parent().unwrap_or(Path::new("."));
    if exists {
        // `.NAME.tmp-TAG` beside `.NAME.old-TAG`.
        let tmp_name = tmp.file_name().unwrap_or_default().to_string_lossy();
        let old = parent.join(tmp_name.replacen(".tmp-", ".old-", 1));
        fs::rename(dir, &old).map_err(|e| io_err(dir, e))?;
        if let Err(e) = fs::rename(tmp, dir) {
            let _ = fs::rename(&old, dir);
            return Err(io_err(dir, e));
        }
        let _ = fs::remove_dir_all(&old);
    } else {
        fs::rename(tmp, dir).map_err(|e| io_err(dir, e))?;
    }
    guard.disarm();
    // Make the rename durable where the platform allows it (best effort).
    let _ = sync_dir(parent);
    Ok(())
}

/// Where a FAB was written and the min and max of each of its components.
struct FabEntry {
    file: String,
    offset: u64,
    min: Vec<f64>,
    max: Vec<f64>,
}

/// Writes the patches of every level of `h` into `root/Level_N/<data_name>` (folders made
/// by [`begin`]): per level, per patch, where its FAB is.
fn write_fabs(root: &Path, h: &Hierarchy, data_name: &str) -> Result<Vec<Vec<FabEntry>>> {
    let ncomp = h.vars.len();
    let mut levels = Vec::with_capacity(h.levels.len());
    for (l, level) in h.levels.iter().enumerate() {
        let mut entries = Vec::with_capacity(level.patches.len());
        if !level.patches.is_empty() {
            let path = root.join(format!("Level_{l}")).join(data_name);
            let file = File::create(&path).map_err(|e| io_err(&path, e))?;
            let mut w = BufWriter::with_capacity(1 << 20, file);
            let mut offset = 0_u64;
            for p in &level.patches {
                let head = format!(
                    "FAB ((8, (64 11 52 0 1 12 0 1023)),(8, (8 7 6 5 4 3 2 1))){} {ncomp}\n",
                    box_text(&p.bx)
                );
                let (bytes, min, max) = fab_bytes(p);
                w.write_all(head.as_bytes())
                    .and_then(|()| w.write_all(&bytes))
                    .map_err(|e| io_err(&path, e))?;
                entries.push(FabEntry {
                    file: data_name.to_string(),
                    offset,
                    min,
                    max,
                });
                offset += (head.len() + bytes.len()) as u64;
            }
            let file = w.into_inner().map_err(|e| io_err(&path, e.into_error()))?;
            file.sync_all().map_err(|e| io_err(&path, e))?;
        }
        levels.push(entries);
    }
    Ok(levels)
}

/// Writes the `Cell_H` of every level (its boxes `boxes[l]` and FABs `fabs[l]`) and the
/// `Header` of `h` into `root`.
fn write_headers(
    root: &Path,
    h: &Hierarchy,
    boxes: &[Vec<IndexBox>],
    fabs: &[Vec<FabEntry>],
) -> Result<()> {
    let ncomp = h.vars.len();
    for (l, (bxs, entries)) in boxes.iter().zip(fabs).enumerate() {
        let mut s = format!("1\n1\n{ncomp}\n0\n({} 0\n", bxs.len());
        for bx in bxs {
            s.push_str(&box_text(bx));
            s.push('\n');
        }
        s.push_str(&format!(")\n{}\n", entries.len()));
        for e in entries {
            s.push_str(&format!("FabOnDisk: {} {}\n", e.file, e.offset));
        }
        s.push('\n');
        for table in [
            entries.iter().map(|e| &e.min).collect::<Vec<_>>(),
            entries.iter().map(|e| &e.max).collect(),
        ] {
            s.push_str(&format!("{},{ncomp}\n", table.len()));
            for row in table {
                for v in row {
                    s.push_str(&sci(*v));
                    s.push(',');
                }
                s.push('\n');
            }
            s.push('\n');
        }
        write_file(
            &root.join(format!("Level_{l}")).join("Cell_H"),
            s.as_bytes(),
        )?;
    }
    write_file(&root.join("Header"), header_text(h, boxes).as_bytes())
}

/// The bytes of a patch's FAB data (component-major, x fastest, `f64` little-endian) and the
/// min and max of each component (NaNs are skipped; NaN if all are NaN).
fn fab_bytes(p: &Patch) -> (Vec<u8>, Vec<f64>, Vec<f64>) {
    let shape = p.bx.shape();
    let [nx, ny, _] = shape;
    let npts = p.bx.n_points();
    let data = p.data.as_standard_layout();
    let values = data.as_slice().unwrap_or_default();
    let mut bytes = vec![0_u8; values.len() * 8];
    bytes
        .par_chunks_mut(npts * 8)
        .zip(values.par_chunks(npts))
        .for_each(|(out, src)| {
            transpose(shape, [1, nx, nx * ny], 0, |o, q| {
                out[q * 8..q * 8 + 8].copy_from_slice(&src[o].to_le_bytes());
            });
        });
    let (min, max) = values
        .chunks(npts)
        .map(|c| {
            let lo = c.iter().copied().fold(f64::NAN, f64::min);
            let hi = c.iter().copied().fold(f64::NAN, f64::max);
            (lo, hi)
        })
        .unzip();
    (bytes, min, max)
}

/// The text of the `Header` of `h` with the boxes `boxes` per level, as AMReX writes it.
fn header_text(h: &Hierarchy, boxes: &[Vec<IndexBox>]) -> String {
    let mut s = format!("{VERSION}\n{}\n", h.vars.len());
    for v in &h.vars {
        s.push_str(v);
        s.push('\n');
    }
    s.push_str(&format!("3\n{}\n{}\n", real(h.time), h.levels.len() - 1));
    for corner in [&h.prob_lo, &h.prob_hi] {
        for x in corner {
            s.push_str(&real(*x));
            s.push(' ');
        }
        s.push('\n');
    }
    for r in &h.ref_ratios {
        s.push_str(&format!("{r} "));
    }
    s.push('\n');
    for level in &h.levels {
        s.push_str(&box_text(&level.domain));
        s.push(' ');
    }
    s.push('\n');
    for level in &h.levels {
        s.push_str(&format!("{} ", level.step));
    }
    s.push('\n');
    for level in &h.levels {
        let d = real(level.dx);
        s.push_str(&format!("{d} {d} {d} \n"));
    }
    s.push_str("0\n0\n");
    for (l, (level, bxs)) in h.levels.iter().zip(boxes).enumerate() {
        s.push_str(&format!(
            "{l} {} {}\n{}\n",
            bxs.len(),
            real(h.time),
            level.step
        ));
        for bx in bxs {
            for d in 0..3 {
                let x = |i: i64| h.prob_lo[d] + (i - level.domain.lo[d]) as f64 * level.dx;
                s.push_str(&format!(
                    "{} {}\n",
                    real(x(bx.lo[d])),
                    real(x(bx.hi[d] + 1))
                ));
            }
        }
        s.push_str(&format!("Level_{l}/Cell\n"));
    }
    s
}

/// Writes a file and flushes it to disk.
fn write_file(path: &Path, bytes: &[u8]) -> Result<()> {
    let mut f = File::create(path).map_err(|e| io_err(path, e))?;
    f.write_all(bytes)
        .and_then(|()| f.sync_all())
        .map_err(|e| io_err(path, e))
}

/// Flushes a folder's entries to disk (on Unix; elsewhere a no-op).
fn sync_dir(dir: &Path) -> Result<()> {
    #[cfg(unix)]
    File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(|e| io_err(dir, e))?;
    #[cfg(not(unix))]
    let _ = dir;
    Ok(())
}

/// Removes a temporary folder when dropped, unless disarmed.
struct RemoveDirOnDrop(Option<PathBuf>);

impl RemoveDirOnDrop {
    fn disarm(mut self) {
        self.0 = None;
    }
}

impl Drop for RemoveDirOnDrop {
    fn drop(&mut self) {
        if let Some(p) = self.0.take() {
            let _ = fs::remove_dir_all(p);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_are_written_as_amrex_reads_them() {
        assert_eq!(real(2.0), "2");
        assert_eq!(real(0.0625), "0.0625");
        assert_eq!(real(1e-7), "1e-7");
        assert_eq!(sci(0.04570089632302692), "4.57008963230269225e-02");
        assert_eq!(sci(-0.125), "-1.25000000000000000e-01");
        assert_eq!(sci(f64::MAX), "1.79769313486231571e+308");
        for x in [0.1, 1.0 / 3.0, -2.5e-310, 6.02e23] {
            assert_eq!(real(x).parse::<f64>().unwrap(), x);
            assert_eq!(sci(x).parse::<f64>().unwrap(), x);
        }
    }

    #[test]
    fn fab_header_formats_and_orders() {
        let h = parse_fab_header(
            b"FAB ((8, (64 11 52 0 1 12 0 1023)),(8, (8 7 6 5 4 3 2 1)))((24,24,0) (39,39,7) (0,0,0)) 31\n\x01",
        )
        .unwrap();
        assert_eq!(
            h.format,
            RealFormat {
                bytes: 8,
                little_endian: true
            }
        );
        assert_eq!((h.bx.lo, h.bx.hi, h.ncomp), ([24, 24, 0], [39, 39, 7], 31));
        let h = parse_fab_header(
            b"FAB ((8, (32 8 23 0 1 9 0 127)),(4, (1 2 3 4)))((0,0,0) (1,1,1) (0,0,0)) 2\n",
        )
        .unwrap();
        assert_eq!(
            h.format,
            RealFormat {
                bytes: 4,
                little_endian: false
            }
        );
        for bad in [
            &b"FAB ((8, (64 11 52 0 1 12 0 1023)),(8, (2 1 4 3 6 5 8 7)))((0,0,0) (1,1,1) (0,0,0)) 2\n"[..],
            b"FAB ((8, (64 11 52 0 1 12 0 1023)),(8, (8 7 6 5 4 3 2 1)))((0,0,0) (1,1,1) (1,1,1)) 2\n",
            b"FAB ((8, (64 11 52 0 1 12 0 1023)),(8, (8 7 6 5 4 3 2 1)))((0,0,0) (1,1,1) (0,0,0)) 2",
            b"FAB: 1 0 IEEE\n",
            b"((((((((((((",
        ] {
            assert!(parse_fab_header(bad).is_err());
        }
    }
}
