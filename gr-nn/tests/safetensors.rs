//! The safetensors writer and reader: the byte layout against the format's definition, a
//! bit-for-bit round trip, the committed file that PyTorch reads (see
//! fixtures/make_torch_goldens.py), atomic writes and the errors for malformed files.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use gr_nn::safetensors::{from_bytes, load, save, to_bytes};
use gr_nn::{NnError, Params};
use ndarray::{arr0, ArrayD, IxDyn};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

/// The tensors of `rust_written.safetensors` (the fixture script checks the same formulas).
fn formula_tensors() -> Vec<(String, ArrayD<f64>)> {
    let a = ArrayD::from_shape_fn(IxDyn(&[2, 3, 4]), |i| {
        (i[0] * 12 + i[1] * 4 + i[2]) as f64 * 0.25 - 1.0
    });
    vec![
        ("a".into(), a),
        ("scalar".into(), arr0(3.5).into_dyn()),
        ("empty".into(), ArrayD::zeros(IxDyn(&[0, 3]))),
        (
            "z.last".into(),
            ArrayD::from_shape_vec(IxDyn(&[3]), vec![1e-300, -0.0, 1.5e300]).unwrap(),
        ),
    ]
}

fn metadata() -> BTreeMap<String, String> {
    BTreeMap::from([
        ("format".to_string(), "pt".to_string()),
        ("writer".to_string(), "gr-nn".to_string()),
    ])
}

fn bytes_of(t: &[(String, ArrayD<f64>)], m: &BTreeMap<String, String>) -> Vec<u8> {
    let views: Vec<_> = t.iter().map(|(n, a)| (n.as_str(), a.view())).collect();
    to_bytes(&views, m).unwrap()
}

fn temp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("gr-nn-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn byte_layout_follows_the_format() {
    let t = formula_tensors();
    let bytes = bytes_of(&t, &metadata());
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    assert_eq!(n % 8, 0, "header padded to 8 bytes");
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    let data = &bytes[8 + n..];
    assert_eq!(header["__metadata__"]["writer"], "gr-nn");
    let mut at = 0;
    for (name, a) in &t {
        let e = &header[name.as_str()];
        assert_eq!(e["dtype"], "F64");
        let shape: Vec<usize> = serde_json::from_value(e["shape"].clone()).unwrap();
        assert_eq!(shape, a.shape());
        let off: Vec<usize> = serde_json::from_value(e["data_offsets"].clone()).unwrap();
        assert_eq!(
            off,
            [at, at + 8 * a.len()],
            "{name}: written in order, no gaps"
        );
        for (k, v) in a.iter().enumerate() {
            assert_eq!(
                data[at + 8 * k..at + 8 * k + 8],
                v.to_le_bytes(),
                "{name}[{k}]"
            );
        }
        at += 8 * a.len();
    }
    assert_eq!(data.len(), at);
}

#[test]
fn round_trip_is_bit_for_bit_and_keeps_the_order() {
    let t = formula_tensors();
    let back = from_bytes(&bytes_of(&t, &metadata()), Path::new("mem")).unwrap();
    assert_eq!(back.metadata, metadata());
    assert_eq!(back.tensors.len(), t.len());
    for ((n0, a0), (n1, a1)) in t.iter().zip(&back.tensors) {
        assert_eq!(n0, n1);
        assert_eq!(a0.shape(), a1.shape());
        assert!(
            a0.iter().zip(a1).all(|(x, y)| x.to_bits() == y.to_bits()),
            "{n0}"
        );
    }
}

#[test]
fn writer_reproduces_the_committed_file() {
    // The committed file is what torch loads in make_torch_goldens.py; regenerate it with
    // GR_NN_WRITE_FIXTURES=1.
    let path = fixture("rust_written.safetensors");
    let t = formula_tensors();
    if std::env::var_os("GR_NN_WRITE_FIXTURES").is_some() {
        let views: Vec<_> = t.iter().map(|(n, a)| (n.as_str(), a.view())).collect();
        save(&path, &views, &metadata()).unwrap();
    }
    assert_eq!(std::fs::read(&path).unwrap(), bytes_of(&t, &metadata()));
}

#[test]
fn reads_a_file_written_by_pytorch() {
    let st = load(&fixture("torch_goldens.safetensors")).unwrap();
    assert!(st.metadata.contains_key("torch"));
    assert_eq!(st.get("conv.weight").unwrap().shape(), [4, 3, 3, 3, 3]);
}

#[test]
fn params_save_and_load_atomically() {
    let dir = temp_dir("params");
    let path = dir.join("p.safetensors");
    let p = Params::new(formula_tensors()).unwrap();
    p.save(&path).unwrap();
    let mut q = p.clone();
    q.set_flat(&vec![2.0; p.num_elements()]).unwrap();
    q.save(&path).unwrap(); // overwrite
    assert_eq!(Params::load(&path).unwrap(), q);
    let names: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names, ["p.safetensors"], "no temporary file left");
    let e = p.save(&dir.join("no/such/dir/p.safetensors")).unwrap_err();
    assert!(
        matches!(e, NnError::Io { .. }) && e.to_string().contains("no/such/dir"),
        "{e}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A file with the header `json` and `data` bytes of data.
fn raw(json: &str, data: usize) -> Vec<u8> {
    let mut b = (json.len() as u64).to_le_bytes().to_vec();
    b.extend(json.as_bytes());
    b.extend(vec![0u8; data]);
    b
}

#[test]
fn malformed_files_are_errors_naming_file_and_tensor() {
    let p = Path::new("bad.safetensors");
    let err = |bytes: Vec<u8>| from_bytes(&bytes, p).unwrap_err().to_string();
    let cases = [
        (vec![1, 2, 3], "too short"),
        (raw(r#"{}"#, 0)[..6].to_vec(), "too short"),
        (
            {
                let mut b = raw("{}", 0);
                b[0] = 200;
                b
            },
            "header length",
        ),
        (raw("[1]", 0), "not a JSON object"),
        (
            raw(
                r#"{"w":{"dtype":"F32","shape":[2],"data_offsets":[0,8]}}"#,
                8,
            ),
            "tensor 'w': dtype F32",
        ),
        (
            raw(
                r#"{"w":{"dtype":"F64","shape":[2],"data_offsets":[0,8]}}"#,
                8,
            ),
            "tensor 'w': data_offsets [0, 8]",
        ),
        (
            raw(
                r#"{"w":{"dtype":"F64","shape":[1],"data_offsets":[8,16]}}"#,
                16,
            ),
            "tensor 'w': data starts at 8",
        ),
        (
            raw(
                r#"{"w":{"dtype":"F64","shape":[1],"data_offsets":[0,8]}}"#,
                16,
            ),
            "cover 8 bytes",
        ),
        (
            raw(
                r#"{"w":{"dtype":"F64","shape":[-1],"data_offsets":[0,8]}}"#,
                8,
            ),
            "tensor 'w': 'shape'",
        ),
        (
            raw(
                r#"{"w":{"dtype":"F64","shape":[1],"data_offsets":[0,8],"x":1}}"#,
                8,
            ),
            "unknown field 'x'",
        ),
        (raw(r#"{"__metadata__":{"a":1}}"#, 0), "__metadata__ 'a'"),
    ];
    for (bytes, want) in cases {
        let e = err(bytes);
        assert!(
            e.starts_with("bad.safetensors: ") && e.contains(want),
            "{e:?} should say {want:?}"
        );
    }
    let e = load(Path::new("/nonexistent/x.safetensors")).unwrap_err();
    assert!(
        matches!(e, NnError::Io { .. }) && e.to_string().contains("/nonexistent/x.safetensors")
    );
}
