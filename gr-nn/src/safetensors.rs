//! Reading and writing the [safetensors] format, `f64` tensors only, readable by PyTorch
//! (`safetensors.torch.load_file`).
//!
//! Layout: an 8-byte little-endian header length `N`; `N` bytes of a JSON object
//! `{name: {"dtype": "F64", "shape": [...], "data_offsets": [begin, end]}, ...}` with an
//! optional `"__metadata__": {string: string}`, padded with spaces to a multiple of 8; then
//! the raw little-endian data, offsets relative to its start. Tensors are written in the
//! order given, so reading them back by increasing offset restores that order.
//!
//! Writes are atomic: the bytes go to a temporary file in the target's directory, which is
//! flushed to disk and renamed over the target.
//!
//! [safetensors]: https://github.com/huggingface/safetensors

use std::collections::BTreeMap;
use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use ndarray::{ArrayD, ArrayViewD, IxDyn};
use serde_json::{json, Map, Value};

use crate::error::{NnError, Result};

/// The largest header accepted (as the reference implementation: 100 MB).
const MAX_HEADER: u64 = 100_000_000;

/// The contents of a safetensors file: tensors in order of their data offsets, and the
/// metadata.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct SafeTensors {
    /// `(name, value)` in file order.
    pub tensors: Vec<(String, ArrayD<f64>)>,
    /// The `__metadata__` entries.
    pub metadata: BTreeMap<String, String>,
}

impl SafeTensors {
    /// The tensor named `name`.
    #[must_use]
    pub fn get(&self, name: &str) -> Option<&ArrayD<f64>> {
        self.tensors.iter().find(|(n, _)| n == name).map(|(_, a)| a)
    }
}

/// The bytes of a safetensors file holding `tensors` (in this order) and `metadata`.
///
/// # Errors
/// [`NnError::InvalidParameter`] for an empty, repeated or reserved (`__metadata__`) name.
pub fn to_bytes(
    tensors: &[(&str, ArrayViewD<'_, f64>)],
    metadata: &BTreeMap<String, String>,
) -> Result<Vec<u8>> {
    let mut header = Map::new();
    let mut at = 0usize;
    for (name, a) in tensors {
        if name.is_empty() || *name == "__metadata__" || header.contains_key(*name) {
            return Err(NnError::invalid(
                "safetensors tensor name",
                format!("'{name}' is empty, reserved or repeated"),
            ));
        }
        let end = at + 8 * a.len();
        header.insert(
            (*name).to_string(),
            json!({"dtype": "F64", "shape": a.shape(), "data_offsets": [at, end]}),
        );
        at = end;
    }
    if !metadata.is_empty() {
        header.insert("__metadata__".into(), json!(metadata));
    }
    let mut head = Value::Object(header).to_string().into_bytes();
    head.resize(head.len().next_multiple_of(8), b' ');
    let mut bytes = Vec::with_capacity(8 + head.len() + at);
    bytes.extend((head.len() as u64).to_le_bytes());
    bytes.extend(head);
    for (_, a) in tensors {
        // Standard (C) order, whatever the view's strides.
        bytes.extend(a.iter().flat_map(|v| v.to_le_bytes()));
    }
    Ok(bytes)
}

/// Writes `tensors` and `metadata` to `path` atomically (temporary file, fsync, rename).
///
/// # Errors
/// As [`to_bytes`]; [`NnError::Io`] naming the file that could not be written.
pub fn save(
    path: &Path,
    tensors: &[(&str, ArrayViewD<'_, f64>)],
    metadata: &BTreeMap<String, String>,
) -> Result<()> {
    let bytes = to_bytes(tensors, metadata)?;
    write_atomic(path, &bytes)
}

/// Writes `bytes` to a temporary file beside `path`, syncs it and renames it to `path`.
fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let io = |p: &Path| {
        let p = p.to_path_buf();
        move |source| NnError::Io { path: p, source }
    };
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let name = path.file_name().ok_or_else(|| NnError::Io {
        path: path.to_path_buf(),
        source: std::io::Error::new(std::io::ErrorKind::InvalidInput, "not a file name"),
    })?;
    let mut tmp_name = std::ffi::OsString::from(".");
    tmp_name.push(name);
    tmp_name.push(format!(".tmp{}", std::process::id()));
    let tmp = dir.join(tmp_name);
    let written = (|| {
        let mut f = fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()
    })();
    if let Err(e) = written.and_then(|()| fs::rename(&tmp, path)) {
        // Best effort: the temporary file is garbage whatever went wrong.
        let _ = fs::remove_file(&tmp);
        return Err(io(path)(e));
    }
    // Persist the rename (best effort: not every platform can open a directory).
    if let Ok(d) = fs::File::open(&dir) {
        let _ = d.sync_all();
    }
    Ok(())
}

/// Reads a safetensors file of `f64` tensors.
///
/// # Errors
/// [`NnError::Io`] if it cannot be read; [`NnError::Format`] naming the file (and the tensor)
/// for a malformed header, another dtype, offsets that do not match the shapes or do not
/// tile the data exactly.
pub fn load(path: &Path) -> Result<SafeTensors> {
    let bytes = fs::read(path).map_err(|source| NnError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    from_bytes(&bytes, path)
}

/// Parses the bytes of a safetensors file; `origin` names it in errors.
///
/// # Errors
/// As [`load`].
pub fn from_bytes(bytes: &[u8], origin: &Path) -> Result<SafeTensors> {
    let bad = |why: String| NnError::Format {
        path: origin.to_path_buf(),
        why,
    };
    let Some((len, rest)) = bytes.split_first_chunk::<8>() else {
        return Err(bad(format!(
            "{} bytes: too short for the 8-byte header length",
            bytes.len()
        )));
    };
    let n = u64::from_le_bytes(*len);
    if n > MAX_HEADER || n > rest.len() as u64 {
        return Err(bad(format!(
            "header length {n} exceeds the file ({} bytes after the length) or {MAX_HEADER}",
            rest.len()
        )));
    }
    let (head, data) = rest.split_at(n as usize);
    let header: Map<String, Value> = serde_json::from_slice(head)
        .map_err(|e| bad(format!("header is not a JSON object: {e}")))?;
    let mut out = SafeTensors::default();
    let mut entries = Vec::new();
    for (name, v) in &header {
        if name == "__metadata__" {
            let m = v
                .as_object()
                .ok_or_else(|| bad("__metadata__ is not an object".into()))?;
            for (k, v) in m {
                let s = v
                    .as_str()
                    .ok_or_else(|| bad(format!("__metadata__ '{k}' is not a string")))?;
                out.metadata.insert(k.clone(), s.to_string());
            }
            continue;
        }
        let tbad = |why: &str| bad(format!("tensor '{name}': {why}"));
        let obj = v
            .as_object()
            .ok_or_else(|| tbad("entry is not an object"))?;
        if let Some(k) = obj
            .keys()
            .find(|k| !["dtype", "shape", "data_offsets"].contains(&k.as_str()))
        {
            return Err(tbad(&format!("unknown field '{k}'")));
        }
        match obj.get("dtype").and_then(Value::as_str) {
            Some("F64") => {}
            Some(d) => return Err(tbad(&format!("dtype {d}; only F64 is supported"))),
            None => return Err(tbad("no dtype")),
        }
        let ints = |key: &str| -> Result<Vec<usize>> {
            obj.get(key)
                .and_then(Value::as_array)
                .and_then(|a| {
                    a.iter()
                        .map(|v| v.as_u64().and_then(|v| usize::try_from(v).ok()))
                        .collect()
                })
                .ok_or_else(|| tbad(&format!("'{key}' is not a list of non-negative integers")))
        };
        let shape = ints("shape")?;
        let offsets = ints("data_offsets")?;
        let &[begin, end] = offsets.as_slice() else {
            return Err(tbad(&format!(
                "data_offsets {offsets:?} is not [begin, end]"
            )));
        };
        let numel = shape.iter().try_fold(1usize, |a, &d| a.checked_mul(d));
        if numel.and_then(|n| n.checked_mul(8)) != end.checked_sub(begin) {
            return Err(tbad(&format!(
                "data_offsets [{begin}, {end}] do not hold shape {shape:?} of 8-byte values"
            )));
        }
        entries.push((begin, end, name.clone(), shape));
    }
    entries.sort();
    let mut at = 0;
    for (begin, end, name, _) in &entries {
        if *begin != at {
            return Err(bad(format!(
                "tensor '{name}': data starts at {begin}, expected {at} (tensors must tile the data without gaps or overlaps)"
            )));
        }
        at = *end;
    }
    if at != data.len() {
        return Err(bad(format!(
            "the tensors cover {at} bytes of data, the file has {}",
            data.len()
        )));
    }
    for (begin, end, name, shape) in entries {
        let values = data[begin..end]
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().unwrap_or_else(|_| unreachable!("8 bytes"))))
            .collect();
        let a = ArrayD::from_shape_vec(IxDyn(&shape), values)
            .unwrap_or_else(|e| unreachable!("length checked: {e}"));
        out.tensors.push((name, a));
    }
    Ok(out)
}
