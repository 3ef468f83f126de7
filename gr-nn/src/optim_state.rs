//! Optimiser state as named arrays (for checkpoints in [`safetensors`](crate::safetensors)).

use ndarray::ArrayD;

use crate::error::{NnError, Result};

/// Named arrays, in order.
pub type StateTensors = Vec<(String, ArrayD<f64>)>;

fn find<'a>(state: &'a StateTensors, opt: &str, name: &str) -> Result<&'a ArrayD<f64>> {
    state
        .iter()
        .find(|(n, _)| n == name)
        .map(|(_, a)| a)
        .ok_or_else(|| {
            NnError::invalid(
                format!("{opt} state"),
                format!(
                    "no entry '{name}' (entries: {})",
                    state
                        .iter()
                        .map(|(n, _)| n.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            )
        })
}

/// The one-element entry `name`.
pub(crate) fn take_scalar(state: &StateTensors, opt: &str, name: &str) -> Result<f64> {
    let a = find(state, opt, name)?;
    match a.iter().next() {
        Some(&v) if a.len() == 1 => Ok(v),
        _ => Err(NnError::shape(
            format!("{opt} state '{name}'"),
            &[],
            a.shape(),
        )),
    }
}

/// The entry `name` as a vector of `n` elements.
pub(crate) fn take_vector(
    state: &StateTensors,
    opt: &str,
    name: &str,
    n: usize,
) -> Result<Vec<f64>> {
    let a = find(state, opt, name)?;
    if a.shape() != [n] {
        return Err(NnError::shape(
            format!("{opt} state '{name}'"),
            &[n],
            a.shape(),
        ));
    }
    Ok(a.iter().copied().collect())
}

/// The entry `name` as a matrix of rows of `n` elements (any number of rows).
pub(crate) fn take_rows(
    state: &StateTensors,
    opt: &str,
    name: &str,
    n: usize,
) -> Result<Vec<Vec<f64>>> {
    let a = find(state, opt, name)?;
    if a.ndim() != 2 || a.shape()[1] != n {
        return Err(NnError::Shape {
            what: format!("{opt} state '{name}'"),
            expected: format!("[rows, {n}]"),
            got: format!("{:?}", a.shape()),
        });
    }
    let a = a.as_standard_layout();
    let data = a
        .as_slice()
        .unwrap_or_else(|| unreachable!("standard layout"));
    Ok((0..a.shape()[0])
        .map(|r| data[r * n..(r + 1) * n].to_vec())
        .collect())
}
