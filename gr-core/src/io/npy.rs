//! `.npy` output of the command-line tools: float64 (`<f8`), C order, written atomically.
//!
//! In memory the per-point outputs and gradients have the variable (or output) axis second,
//! (box, var, x, y, z), like [`Boxes`](crate::Boxes); on disk they have it last,
//! (box, x, y, z, var), the layout of the reference data (`../shared/data/README.md`): element
//! `[b, x, y, z, v]` is at flat C index `(((b·nx + x)·ny + y)·nz + z)·nv + v`.

use std::fs::File;
use std::io::BufReader;
use std::path::Path;

use ndarray::{Array5, ArrayD};
use ndarray_npy::{ReadNpyExt, WriteNpyExt};

use crate::error::{GrError, Result};
use crate::grtl::{io_err, write_atomic};

/// Writes per-point outputs, given with axes (box, output, x, y, z) (e.g. Ham, Mom1..3 on the
/// interior points), as a `.npy` file of shape (box, x, y, z, output) in C order.
///
/// The write is atomic (temporary file in the same folder, then rename).
///
/// # Errors
/// [`GrError::Io`] or [`GrError::Npy`] naming `path` if the file cannot be written.
pub fn write_interior_outputs(path: &Path, outputs: &Array5<f64>) -> Result<()> {
    write_var_last(path, outputs)
}

/// Writes a gradient with respect to the box data, given with axes (box, var, x, y, z) like
/// [`Boxes::data`](crate::Boxes), as a `.npy` file of shape (box, x, y, z, var) in C order.
///
/// The write is atomic (temporary file in the same folder, then rename).
///
/// # Errors
/// [`GrError::Io`] or [`GrError::Npy`] naming `path` if the file cannot be written.
pub fn write_gradient(path: &Path, gradient: &Array5<f64>) -> Result<()> {
    write_var_last(path, gradient)
}

/// Writes box data, given with axes (box, var, x, y, z) like [`Boxes::data`](crate::Boxes)
/// (e.g. interpolated boxes), as a `.npy` file of shape (box, x, y, z, var) in C order.
///
/// The write is atomic (temporary file in the same folder, then rename).
///
/// # Errors
/// [`GrError::Io`] or [`GrError::Npy`] naming `path` if the file cannot be written.
pub fn write_boxes(path: &Path, data: &Array5<f64>) -> Result<()> {
    write_var_last(path, data)
}

/// Reads a `.npy` file of float64 values of any shape (C or Fortran order, either byte order).
///
/// # Errors
/// [`GrError::Io`] naming `path` if it cannot be opened; [`GrError::Npy`] naming `path` if it
/// is not a valid `.npy` file of float64 values.
pub fn read_f64(path: &Path) -> Result<ArrayD<f64>> {
    let file = File::open(path).map_err(|e| io_err(path, e))?;
    ArrayD::<f64>::read_npy(BufReader::new(file)).map_err(|e| GrError::Npy {
        path: path.to_path_buf(),
        message: format!("cannot read as a float64 .npy file: {e}"),
    })
}

/// Moves axis 1 of a 5-D array last and writes it in C order.
fn write_var_last(path: &Path, a: &Array5<f64>) -> Result<()> {
    let permuted = a.view().permuted_axes([0, 2, 3, 4, 1]);
    // A standard-layout copy, so the file is C order (`fortran_order: False`) and is written
    // in one block.
    let c_order = permuted.as_standard_layout();
    write_atomic(path, |w| {
        c_order.write_npy(w).map_err(|e| GrError::Npy {
            path: path.to_path_buf(),
            message: format!("cannot write .npy file: {e}"),
        })
    })
}
