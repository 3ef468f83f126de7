//! Validation of [`Boxes`] before they are used: finiteness, and the inputs of the CCZ4
//! constraints (χ > 0 and a positive definite conformal metric).
//!
//! Each check reports the first offending point (box, `(x, y, z)` and variable) with its
//! values, so that a bad file can be traced. `origin` names where the data came from (a file
//! name or a description) and starts every message.

use std::ops::Range;

use ndarray::{CowArray, Ix5};
use rayon::prelude::*;

use crate::boxes::{var_indices, Boxes};
use crate::error::{GrError, Result};

/// Kernel name used in [`GrError::MissingField`] by [`check_constraint_inputs`].
pub const CCZ4_CONSTRAINTS_KERNEL: &str = "CCZ4 constraints";

/// The variables [`check_constraint_inputs`] reads: χ and the six stored components of `h_ij`.
pub const CONSTRAINT_CHECK_VARS: [&str; 7] = ["chi", "h11", "h12", "h13", "h22", "h23", "h33"];

/// Checks that every value is finite (neither NaN nor infinite).
///
/// "First" is in the memory order of [`Boxes::data`]: lowest box, then variable (in the order
/// of [`Boxes::vars`]), then x, y, z.
///
/// # Errors
/// [`GrError::NonFinite`] with the box, point, variable name and value of the first
/// non-finite value.
pub fn check_finite(boxes: &Boxes, origin: &str) -> Result<()> {
    let all: Vec<usize> = (0..boxes.vars.len()).collect();
    check_finite_vars(boxes, &all, origin)
}

/// Values scanned by one parallel task of the checks.
const CHUNK: usize = 1 << 14;

/// The points `0..n3` of a field in the ranges that the checks' parallel tasks scan.
fn point_chunks(n3: usize) -> impl Iterator<Item = Range<usize>> {
    (0..n3.div_ceil(CHUNK)).map(move |c| c * CHUNK..((c + 1) * CHUNK).min(n3))
}

/// The values of `data` (already in standard layout), or the error naming `origin` if they are
/// not one slice.
fn slice_of<'a>(data: &'a CowArray<'_, f64, Ix5>, origin: &str) -> Result<&'a [f64]> {
    data.as_slice().ok_or_else(|| GrError::Shape {
        what: format!("{origin}: box data"),
        expected: "standard layout".into(),
        got: "non-contiguous array".into(),
    })
}

/// [`check_finite`] of the variables `vars` (indices into `boxes.vars`, ascending) only, in
/// place: "first" in memory order among them.
fn check_finite_vars(boxes: &Boxes, vars: &[usize], origin: &str) -> Result<()> {
    let data = boxes.data.as_standard_layout();
    let s = slice_of(&data, origin)?;
    let shape = data.shape().to_vec();
    let (nv, nx, ny, nz) = (shape[1], shape[2], shape[3], shape[4]);
    let n3 = nx * ny * nz;
    // Chunks of every (box, variable) in memory order, in parallel, each scanned sequentially
    // (vectorisable); then the exact index in the first bad chunk.
    let chunks: Vec<Range<usize>> = (0..shape[0])
        .flat_map(|b| vars.iter().map(move |&v| (b * nv + v) * n3))
        .flat_map(|start| point_chunks(n3).map(move |r| start + r.start..start + r.end))
        .collect();
    let found = chunks
        .par_iter()
        .position_first(|r| !s[r.clone()].iter().all(|v| v.is_finite()))
        .and_then(|c| {
            let r = chunks[c].clone();
            s[r.clone()]
                .iter()
                .position(|v| !v.is_finite())
                .map(|i| r.start + i)
        });
    let Some(k) = found else {
        return Ok(());
    };
    let z = k % nz;
    let y = (k / nz) % ny;
    let x = (k / (nz * ny)) % nx;
    let var = (k / (nz * ny * nx)) % nv;
    let boxi = k / (nz * ny * nx * nv);
    Err(GrError::NonFinite {
        origin: origin.to_string(),
        var: boxes
            .vars
            .get(var)
            .cloned()
            .unwrap_or_else(|| format!("variable #{var}")),
        boxi,
        x,
        y,
        z,
        value: data[[boxi, var, x, y, z]],
    })
}

/// Checks the inputs of the CCZ4 constraints at every point: χ > 0 (the constraints divide by
/// χ) and the conformal metric `h_ij` positive definite (it is inverted), by Sylvester's
/// criterion on the leading principal minors: h11 > 0, h11 h22 − h12² > 0, det h > 0.
///
/// Only `chi` and `h11, h12, h13, h22, h23, h33` are read (any other variables may be present
/// or absent). NaN fails both conditions. The first bad point is the first in the order box,
/// x, y, z; the message gives its values and how many points fail each condition.
///
/// # Errors
/// * [`GrError::MissingField`] (kernel `"CCZ4 constraints"`) if one of the seven variables is
///   not in `boxes.vars`;
/// * [`GrError::BadState`] at the first point where χ ≤ 0 or h is not positive definite.
pub fn check_constraint_inputs(boxes: &Boxes, origin: &str) -> Result<()> {
    let idx = var_indices(&boxes.vars, &CONSTRAINT_CHECK_VARS, CCZ4_CONSTRAINTS_KERNEL)?;
    let data = boxes.data.as_standard_layout();
    let values = slice_of(&data, origin)?;
    let s = data.shape();
    let (n_boxes, nv, n3) = (s[0], s[1], s[2] * s[3] * s[4]);
    let (ny, nz) = (s[3], s[4]);
    if n3 == 0 {
        return Ok(());
    }

    // Per chunk of points of a box, in order: (points with bad chi, points with bad h, first
    // bad point (box, point)).
    type Counts = (usize, usize, Option<(usize, usize)>);
    let chunks: Vec<(usize, Range<usize>)> = (0..n_boxes)
        .flat_map(|b| point_chunks(n3).map(move |r| (b, r)))
        .collect();
    let per_chunk: Vec<Counts> = chunks
        .par_iter()
        .map(|&(b, Range { start: p0, end: p1 })| {
            let field = |i: usize| {
                let at = (b * nv + idx[i]) * n3;
                &values[at + p0..at + p1]
            };
            let f: [&[f64]; 7] = std::array::from_fn(field);
            let (mut bad_chi, mut bad_h, mut first) = (0, 0, None);
            // One index into seven slices: a range loop is the clear form here.
            #[allow(clippy::needless_range_loop)]
            for p in 0..p1 - p0 {
                let u: [f64; 7] = std::array::from_fn(|i| f[i][p]);
                let (chi_ok, h_ok) = (chi_ok(u[0]), metric_ok(&u[1..]));
                bad_chi += usize::from(!chi_ok);
                bad_h += usize::from(!h_ok);
                if first.is_none() && !(chi_ok && h_ok) {
                    first = Some((b, p0 + p));
                }
            }
            (bad_chi, bad_h, first)
        })
        .collect();

    let bad_chi: usize = per_chunk.iter().map(|r| r.0).sum();
    let bad_h: usize = per_chunk.iter().map(|r| r.1).sum();
    let Some((boxi, p)) = per_chunk.iter().find_map(|r| r.2) else {
        return Ok(());
    };
    let total = n_boxes * n3;
    let at = |i: usize| values[(boxi * nv + idx[i]) * n3 + p];
    let u: [f64; 7] = std::array::from_fn(at);
    let mut what = Vec::new();
    if !chi_ok(u[0]) {
        what.push(format!(
            "chi = {} is not > 0 (the constraints divide by chi)",
            num(u[0])
        ));
    }
    if !metric_ok(&u[1..]) {
        let (m1, m2, m3) = minors(&u[1..]);
        what.push(format!(
            "conformal metric h is not positive definite: (h11, h12, h13, h22, h23, h33) = ({}, {}, {}, {}, {}, {}), leading minors h11 = {}, h11 h22 - h12^2 = {}, det h = {} (all must be > 0)",
            num(u[1]), num(u[2]), num(u[3]), num(u[4]), num(u[5]), num(u[6]),
            num(m1), num(m2), num(m3)
        ));
    }
    let what = format!(
        "{} [chi <= 0 at {bad_chi} and h not positive definite at {bad_h} of {total} points]",
        what.join("; ")
    );
    Err(GrError::BadState {
        origin: origin.to_string(),
        what,
        boxi,
        x: p / (ny * nz),
        y: (p / nz) % ny,
        z: p % nz,
    })
}

/// Checks the inputs of a kernel that reads the components `inputs`: every value of those
/// variables finite ([`check_finite`] on them alone), and, where the kernel reads χ and the
/// conformal metric (`chi`, `h11 .. h33`), [`check_constraint_inputs`].
///
/// Variables the kernel does not read are not looked at (a box file may carry anything in
/// them); an input the boxes lack is left to the kernel, whose error names it.
///
/// # Errors
/// [`GrError::NonFinite`] or [`GrError::BadState`] at the first bad point.
pub fn check_kernel_inputs(boxes: &Boxes, inputs: &[&str], origin: &str) -> Result<()> {
    let mut read: Vec<usize> = inputs.iter().filter_map(|n| boxes.var_index(n)).collect();
    read.sort_unstable();
    read.dedup();
    check_finite_vars(boxes, &read, origin)?;
    let reads = |n: &str| inputs.contains(&n) && boxes.var_index(n).is_some();
    if CONSTRAINT_CHECK_VARS.iter().all(|n| reads(n)) {
        check_constraint_inputs(boxes, origin)?;
    }
    Ok(())
}

/// Leading principal minors of the symmetric 3×3 matrix stored as (11, 12, 13, 22, 23, 33).
fn minors(h: &[f64]) -> (f64, f64, f64) {
    let (h11, h12, h13, h22, h23, h33) = (h[0], h[1], h[2], h[3], h[4], h[5]);
    let m2 = h11 * h22 - h12 * h12;
    let det = h11 * (h22 * h33 - h23 * h23) - h12 * (h12 * h33 - h23 * h13)
        + h13 * (h12 * h23 - h22 * h13);
    (h11, m2, det)
}

/// χ > 0; false for NaN.
fn chi_ok(chi: f64) -> bool {
    chi > 0.0
}

/// Sylvester's criterion; false for NaN.
fn metric_ok(h: &[f64]) -> bool {
    let (m1, m2, m3) = minors(h);
    m1 > 0.0 && m2 > 0.0 && m3 > 0.0
}

/// Formats a value compactly and exactly (shortest round-trip digits).
fn num(v: f64) -> String {
    let a = v.abs();
    if v == 0.0 || (1e-4..1e6).contains(&a) || !v.is_finite() {
        format!("{v}")
    } else {
        format!("{v:e}")
    }
}

#[cfg(test)]
mod tests {
    use ndarray::Array5;

    use super::*;

    /// Two boxes of 26³ points (more than one chunk per field) of a flat state, variables
    /// `a`, the seven the constraint check reads, and `z`.
    fn flat() -> Boxes {
        let mut vars: Vec<String> = vec!["a".into()];
        vars.extend(CONSTRAINT_CHECK_VARS.iter().map(|s| s.to_string()));
        vars.push("z".into());
        let mut data = Array5::zeros((2, vars.len(), 26, 26, 26));
        for v in ["chi", "h11", "h22", "h33"] {
            let i = vars.iter().position(|n| n == v).unwrap();
            data.slice_mut(ndarray::s![.., i, .., .., ..]).fill(1.0);
        }
        Boxes::new(data, vars).unwrap()
    }

    /// The first non-finite value in memory order among the variables read is reported, and
    /// the variables the kernel does not read are not looked at.
    #[test]
    fn the_first_bad_value_of_the_variables_read_is_reported() {
        let mut b = flat();
        let z = b.var_index("z").unwrap();
        b.data[[0, z, 0, 0, 0]] = f64::NAN;
        let h12 = b.var_index("h12").unwrap();
        b.data[[1, h12, 20, 3, 4]] = f64::INFINITY;
        b.data[[1, h12, 25, 0, 0]] = f64::NAN;
        let chi = b.var_index("chi").unwrap();
        b.data[[1, chi, 21, 0, 0]] = f64::NAN;
        let inputs = ["h12", "chi", "a"];
        match check_kernel_inputs(&b, &inputs, "t").unwrap_err() {
            GrError::NonFinite {
                var, boxi, x, y, z, ..
            } => assert_eq!((var.as_str(), boxi, x, y, z), ("chi", 1, 21, 0, 0)),
            e => panic!("{e}"),
        }
        b.data[[1, chi, 21, 0, 0]] = 1.0;
        match check_kernel_inputs(&b, &inputs, "t").unwrap_err() {
            GrError::NonFinite { var, boxi, x, .. } => {
                assert_eq!((var.as_str(), boxi, x), ("h12", 1, 20));
            }
            e => panic!("{e}"),
        }
        // Every variable: `z` of box 0 comes first.
        match check_finite(&b, "t").unwrap_err() {
            GrError::NonFinite { var, boxi, .. } => assert_eq!((var.as_str(), boxi), ("z", 0)),
            e => panic!("{e}"),
        }
    }

    /// The first bad point of the constraint inputs across chunks and boxes, and the counts.
    #[test]
    fn bad_points_are_counted_and_the_first_is_located() {
        let mut b = flat();
        assert!(check_constraint_inputs(&b, "t").is_ok());
        let chi = b.var_index("chi").unwrap();
        let h11 = b.var_index("h11").unwrap();
        b.data[[1, chi, 25, 25, 25]] = -1.0;
        b.data[[1, h11, 24, 1, 2]] = 0.0;
        b.data[[0, h11, 25, 0, 1]] = -2.0;
        match check_constraint_inputs(&b, "t").unwrap_err() {
            GrError::BadState {
                boxi,
                x,
                y,
                z,
                what,
                ..
            } => {
                assert_eq!((boxi, x, y, z), (0, 25, 0, 1));
                assert!(
                    what.contains("chi <= 0 at 1 and h not positive definite at 2 of 35152"),
                    "{what}"
                );
            }
            e => panic!("{e}"),
        }
    }
}
