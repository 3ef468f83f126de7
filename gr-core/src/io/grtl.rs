//! Reader and writer for GRTL box files (`.dat`).
//!
//! A GRTL box file is raw little-endian IEEE float64 with no header: a sequence of cubic boxes
//! of `N³` points, one after another. Within a box the point order is x fastest, then y, then
//! z, and the `V` variables of a point are contiguous, so the byte offset of
//! (box `b`, point `(x, y, z)`, variable `v`) is
//!
//! ```text
//! 8 * ((((b*N + z)*N + y)*N + x)*V + v)
//! ```
//!
//! The file stores neither `N` nor the variable names: the reader is told both, and the writer
//! writes the variables in the order of [`Boxes::vars`]. In memory the data is transposed into
//! the (box, variable, x, y, z) layout of [`Boxes`].
//!
//! Writes are atomic: the data goes to a temporary file in the destination folder, which is
//! flushed to disk and then renamed over the destination, so an interrupted write never
//! leaves a truncated file behind.

use std::fs::{self, File, OpenOptions};
use std::io::{self, BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use ndarray::Array5;
use rayon::prelude::*;

use crate::boxes::{Boxes, CCZ4_VARS};
use crate::error::{GrError, Result};

/// Bytes per stored value.
const F64_BYTES: usize = std::mem::size_of::<f64>();

/// Reads a GRTL box file of the 25 CCZ4 variables ([`CCZ4_VARS`], in file order) with boxes of
/// `n³` points.
///
/// # Errors
/// As [`read_with_vars`].
pub fn read(path: &Path, n: usize) -> Result<Boxes> {
    read_with_vars(path, n, &CCZ4_VARS)
}

/// Reads a GRTL box file with boxes of `n³` points and the variables `vars` per point (in file
/// order), e.g. the CCZ4 variables followed by `"phi"` and `"Pi"` for a scalar field.
///
/// The number of boxes follows from the file size. The result has axes
/// (box, variable, x, y, z) in standard layout.
///
/// # Errors
/// * [`GrError::InvalidParameter`] if `n < 1`, `vars` is empty or names a variable twice, or
///   one box would not fit in memory;
/// * [`GrError::Io`] (with the path) if the file cannot be opened or read, or is empty;
/// * [`GrError::BadFileSize`] if the size is not a multiple of `n³ · vars.len() · 8` bytes.
pub fn read_with_vars(path: &Path, n: usize, vars: &[&str]) -> Result<Boxes> {
    check_vars(path, vars)?;
    let v = vars.len();
    let box_bytes = box_bytes(path, n, v)?;

    let mut file = File::open(path).map_err(|e| io_err(path, e))?;
    let size = file.metadata().map_err(|e| io_err(path, e))?.len();
    check_size(path, size, n, v, box_bytes)?;
    // Capacity is a hint only: a file that grows or shrinks while it is read is caught below.
    let mut bytes = Vec::with_capacity(usize::try_from(size).unwrap_or(0));
    file.read_to_end(&mut bytes).map_err(|e| io_err(path, e))?;
    let size = bytes.len() as u64;
    check_size(path, size, n, v, box_bytes)?;

    let n3 = n * n * n;
    let per_box = n3 * v;
    let n_boxes = bytes.len() / (per_box * F64_BYTES);
    let mut data = vec![0.0_f64; n_boxes * per_box];
    // One box per task (see `transpose_box`).
    data.par_chunks_mut(per_box)
        .zip(bytes.par_chunks(per_box * F64_BYTES))
        .for_each(|(out, raw)| {
            transpose_box(n, v, |o, k| {
                let mut b = [0_u8; F64_BYTES];
                b.copy_from_slice(&raw[k * F64_BYTES..(k + 1) * F64_BYTES]);
                out[o] = f64::from_le_bytes(b);
            });
        });
    let data = Array5::from_shape_vec((n_boxes, v, n, n, n), data).map_err(|e| GrError::Shape {
        what: format!("{}: box data", path.display()),
        expected: format!("({n_boxes}, {v}, {n}, {n}, {n})"),
        got: e.to_string(),
    })?;
    Boxes::new(data, vars.iter().map(|s| (*s).to_string()).collect())
}

/// Writes `boxes` as a GRTL box file: the variables in the order of `boxes.vars`, boxes of
/// `N³` points one after another (see the [module documentation](self)).
///
/// The file is written atomically (temporary file in the same folder, flushed, then renamed
/// over `path`); an existing file at `path` is replaced only once the new one is complete.
///
/// # Errors
/// * [`GrError::Shape`] if the boxes are not cubic or `vars` does not match the variable axis;
/// * [`GrError::InvalidParameter`] if there are no boxes, no variables or no points (such a
///   file could not be read back);
/// * [`GrError::Io`] (with the path) if the file cannot be written.
pub fn write(path: &Path, boxes: &Boxes) -> Result<()> {
    let s = boxes.data.shape();
    let (n_boxes, v, n) = (s[0], s[1], s[2]);
    if s[2] != s[3] || s[3] != s[4] || s[1] != boxes.vars.len() {
        return Err(GrError::Shape {
            what: format!("{}: box data (box, variable, x, y, z)", path.display()),
            expected: format!("(boxes, {}, N, N, N)", boxes.vars.len()),
            got: format!("{s:?}"),
        });
    }
    if n_boxes == 0 || v == 0 || n == 0 {
        return Err(GrError::InvalidParameter {
            name: format!("boxes to write to {}", path.display()),
            why: format!(
                "shape {s:?} holds no values; a GRTL file needs at least one box, one variable and one point"
            ),
        });
    }
    let data = boxes.data.as_standard_layout();
    let Some(values) = data.as_slice() else {
        // `as_standard_layout` always gives a contiguous array; kept as an error, not a panic.
        return Err(GrError::Shape {
            what: format!("{}: box data", path.display()),
            expected: "standard layout".into(),
            got: "non-contiguous array".into(),
        });
    };

    let n3 = n * n * n;
    let per_box = n3 * v;
    let mut bytes = vec![0_u8; n_boxes * per_box * F64_BYTES];
    bytes
        .par_chunks_mut(per_box * F64_BYTES)
        .zip(values.par_chunks(per_box))
        .for_each(|(out, src)| {
            transpose_box(n, v, |o, k| {
                out[k * F64_BYTES..(k + 1) * F64_BYTES].copy_from_slice(&src[o].to_le_bytes());
            });
        });
    write_atomic(path, |w| w.write_all(&bytes).map_err(|e| io_err(path, e)))
}

/// Edge of the cubic point tiles of [`transpose_box`].
const TILE: usize = 8;

/// Visits every value of one box as `f(o, k)`, with `o` its index in the (variable, x, y, z)
/// layout of [`Boxes`] and `k` its index in the file layout (z, y, x, variable).
///
/// The two layouts are each other's axis reversal, so one side is always strided. The points
/// are visited in cubic tiles of [`TILE`]³: a tile touches `TILE²` short file rows and
/// `TILE · v` output planes, so for any `n` its cache lines and pages stay in cache while every
/// (variable, x, y) writes one contiguous run along z.
fn transpose_box(n: usize, v: usize, mut f: impl FnMut(usize, usize)) {
    for z0 in (0..n).step_by(TILE) {
        let z1 = (z0 + TILE).min(n);
        for y0 in (0..n).step_by(TILE) {
            let y1 = (y0 + TILE).min(n);
            for x0 in (0..n).step_by(TILE) {
                let x1 = (x0 + TILE).min(n);
                for var in 0..v {
                    for x in x0..x1 {
                        for y in y0..y1 {
                            let o = ((var * n + x) * n + y) * n;
                            for z in z0..z1 {
                                f(o + z, ((z * n + y) * n + x) * v + var);
                            }
                        }
                    }
                }
            }
        }
    }
}

/// Writes a file atomically: `write` fills a buffered temporary file in the folder of `path`,
/// which is then flushed, synced to disk and renamed to `path`. On any error the temporary
/// file is removed and an existing file at `path` is left untouched.
///
/// `write` reports its own errors (it is given the writer only; errors should name `path`).
///
/// # Errors
/// [`GrError::Io`] naming `path` (and the temporary file where it concerns it), or the error
/// of `write`.
pub fn write_atomic<F>(path: &Path, write: F) -> Result<()>
where
    F: FnOnce(&mut BufWriter<File>) -> Result<()>,
{
    write_atomic_path(path, |tmp| {
        let file = OpenOptions::new()
            .write(true)
            .truncate(true)
            .open(tmp)
            .map_err(|e| tmp_err(path, tmp, e))?;
        let mut w = BufWriter::new(file);
        write(&mut w)?;
        w.into_inner()
            .map_err(|e| tmp_err(path, tmp, e.into_error()))?;
        Ok(())
    })
}

/// Writes a file atomically through a library that opens files by name (HDF5): `write` is
/// given the path of a new, empty temporary file in the folder of `path`, which it overwrites
/// and closes; the file is then synced to disk and renamed to `path`. On any error the
/// temporary file is removed and an existing file at `path` is left untouched.
///
/// The temporary name (`.NAME.tmp-PID-N`) is reserved by creating the file exclusively before
/// `write` runs, so two writers never share one. `write` reports its own errors (they should
/// name `path`).
///
/// # Errors
/// [`GrError::Io`] naming `path` (and the temporary file where it concerns it), or the error
/// of `write`.
pub fn write_atomic_path<F>(path: &Path, write: F) -> Result<()>
where
    F: FnOnce(&Path) -> Result<()>,
{
    static COUNTER: AtomicU64 = AtomicU64::new(0);

    let Some(file_name) = path.file_name() else {
        return Err(io_err(
            path,
            io::Error::new(io::ErrorKind::InvalidInput, "not a file path"),
        ));
    };
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    let tmp = dir.join(format!(
        ".{}.tmp-{}-{}",
        file_name.to_string_lossy(),
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed)
    ));

    OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(&tmp)
        .map_err(|e| tmp_err(path, &tmp, e))?;
    let guard = RemoveOnDrop(Some(tmp.clone()));
    write(&tmp)?;
    File::open(&tmp)
        .and_then(|f| f.sync_all())
        .map_err(|e| tmp_err(path, &tmp, e))?;
    fs::rename(&tmp, path).map_err(|e| {
        io_err(
            path,
            io::Error::new(
                e.kind(),
                format!("renaming temporary file {} over it: {e}", tmp.display()),
            ),
        )
    })?;
    guard.disarm();
    // Make the rename itself durable where the platform allows it (best effort).
    #[cfg(unix)]
    if let Ok(d) = File::open(dir) {
        let _ = d.sync_all();
    }
    Ok(())
}

/// A [`GrError::Io`] for `path` about its temporary file `tmp`.
fn tmp_err(path: &Path, tmp: &Path, e: io::Error) -> GrError {
    io_err(
        path,
        io::Error::new(e.kind(), format!("temporary file {}: {e}", tmp.display())),
    )
}

/// Writes `bytes` to `path` atomically, as [`write_atomic`].
///
/// # Errors
/// [`GrError::Io`] naming `path`.
pub fn write_bytes_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic(path, |w| w.write_all(bytes).map_err(|e| io_err(path, e)))
}

/// Removes a temporary file when dropped, unless disarmed.
struct RemoveOnDrop(Option<PathBuf>);

impl RemoveOnDrop {
    fn disarm(mut self) {
        self.0 = None;
    }
}

impl Drop for RemoveOnDrop {
    fn drop(&mut self) {
        if let Some(p) = self.0.take() {
            let _ = fs::remove_file(p);
        }
    }
}

/// A [`GrError::Io`] for `path`.
pub(crate) fn io_err(path: &Path, source: io::Error) -> GrError {
    GrError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Checks the variable list of a read.
fn check_vars(path: &Path, vars: &[&str]) -> Result<()> {
    if vars.is_empty() {
        return Err(GrError::InvalidParameter {
            name: format!("variable list for {}", path.display()),
            why: "it is empty; a GRTL file needs at least one variable per point".into(),
        });
    }
    for (i, a) in vars.iter().enumerate() {
        if vars[..i].contains(a) {
            return Err(GrError::InvalidParameter {
                name: format!("variable list for {}", path.display()),
                why: format!("'{a}' appears more than once"),
            });
        }
    }
    Ok(())
}

/// Bytes per box, `n³ · v · 8`, checked for `n ≥ 1` and overflow.
fn box_bytes(path: &Path, n: usize, v: usize) -> Result<u64> {
    if n < 1 {
        return Err(GrError::InvalidParameter {
            name: format!("box size N for {}", path.display()),
            why: format!("N = {n}; a box needs at least 1 point per edge"),
        });
    }
    let bytes = (n as u64)
        .checked_mul(n as u64)
        .and_then(|x| x.checked_mul(n as u64))
        .and_then(|x| x.checked_mul(v as u64))
        .and_then(|x| x.checked_mul(F64_BYTES as u64))
        .filter(|&b| usize::try_from(b).is_ok());
    bytes.ok_or_else(|| GrError::InvalidParameter {
        name: format!("box size N for {}", path.display()),
        why: format!("one box of {n}^3 points x {v} variables does not fit in memory"),
    })
}

/// Checks that a file of `size` bytes holds a whole, non-zero number of boxes.
fn check_size(path: &Path, size: u64, n: usize, v: usize, box_bytes: u64) -> Result<()> {
    if size == 0 {
        return Err(io_err(
            path,
            io::Error::new(
                io::ErrorKind::InvalidData,
                format!(
                    "the file is empty; a GRTL box file holds at least one box of {n}^3 points x {v} variables x 8 bytes = {box_bytes} bytes"
                ),
            ),
        ));
    }
    // `u64::is_multiple_of` needs Rust 1.87; the workspace supports 1.85.
    #[allow(clippy::manual_is_multiple_of)]
    let whole_boxes = size % box_bytes == 0;
    if !whole_boxes {
        return Err(GrError::BadFileSize {
            path: path.to_path_buf(),
            size,
            n,
            vars: v,
            box_bytes,
        });
    }
    if usize::try_from(size).is_err() {
        return Err(io_err(
            path,
            io::Error::new(
                io::ErrorKind::OutOfMemory,
                format!("{size} bytes do not fit in memory"),
            ),
        ));
    }
    Ok(())
}
