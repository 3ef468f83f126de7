//! GRTL box-file reader/writer, validation and `.npy` output, against the shared test data
//! (`../shared/data`, see its README: "Conventions" and section 1).

use std::fs;
use std::path::{Path, PathBuf};

use gr_core::{check_constraint_inputs, check_finite, grtl, npy, Boxes, GrError, CCZ4_VARS};
use ndarray::{Array5, ShapeBuilder};
use serde_json::Value;

/// The shared data folder, `<workspace>/../shared/data`.
fn data_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data")
}

/// A file of the shared data folder; fails clearly if it is absent.
fn data_file(rel: &str) -> PathBuf {
    let p = data_dir().join(rel);
    assert!(
        p.is_file(),
        "test data {} not found (expected the shared data folder next to the workspace)",
        p.display()
    );
    p
}

/// A JSON file of the shared data folder.
fn meta(rel: &str) -> Value {
    let text = fs::read_to_string(data_file(rel)).expect("read meta json");
    serde_json::from_str(&text).expect("parse meta json")
}

/// A fresh, empty scratch folder for one test.
fn scratch(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("grtl_io-{name}"));
    let _ = fs::remove_dir_all(&d);
    fs::create_dir_all(&d).expect("create scratch dir");
    d
}

/// The names of the files in a folder, sorted.
fn listing(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = fs::read_dir(dir)
        .expect("read dir")
        .map(|e| {
            e.expect("dir entry")
                .file_name()
                .to_string_lossy()
                .into_owned()
        })
        .collect();
    v.sort();
    v
}

/// The value at (box b, point (x, y, z), variable v) of a raw GRTL file, straight from the
/// documented byte offset `8 * ((((b*N + z)*N + y)*N + x)*V + v)`.
#[allow(clippy::too_many_arguments)]
fn raw_at(
    bytes: &[u8],
    n: usize,
    nv: usize,
    b: usize,
    x: usize,
    y: usize,
    z: usize,
    v: usize,
) -> f64 {
    let off = 8 * ((((b * n + z) * n + y) * n + x) * nv + v);
    f64::from_le_bytes(bytes[off..off + 8].try_into().expect("8 bytes"))
}

fn f(v: &Value) -> f64 {
    v.as_f64().expect("json number")
}

/// The numbers (one, or the elements of a flat list) at a key path of a JSON text, parsed with
/// Rust's correctly rounded `str::parse`. (serde_json's default float parser, without its
/// `float_roundtrip` feature, can be 1 ulp off, which would spoil exact comparisons.) Each key
/// is searched for after the previous one, so the path must lead to the first such key.
fn exact(text: &str, path: &[&str]) -> Vec<f64> {
    let mut pos = 0;
    for key in path {
        let pat = format!("\"{key}\"");
        pos += text[pos..]
            .find(&pat)
            .unwrap_or_else(|| panic!("key {key} of {path:?}"))
            + pat.len();
    }
    let rest = text[pos..]
        .trim_start()
        .strip_prefix(':')
        .expect("':'")
        .trim_start();
    let (body, list) = match rest.strip_prefix('[') {
        Some(r) => (&r[..r.find(']').expect("']'")], true),
        None => (&rest[..rest.find([',', '}']).unwrap_or(rest.len())], false),
    };
    let nums: Vec<f64> = body
        .split(',')
        .map(|t| {
            let t = t.trim();
            let end = t
                .find(|c: char| !(c.is_ascii_digit() || "+-.eE".contains(c)))
                .unwrap_or(t.len());
            t[..end]
                .parse()
                .unwrap_or_else(|e| panic!("number {t:?} at {path:?}: {e}"))
        })
        .collect();
    assert!(list || nums.len() == 1);
    nums
}

/// Max |value| of a variable over all boxes and points.
fn max_abs(boxes: &Boxes, var: usize) -> f64 {
    boxes
        .data
        .slice(ndarray::s![.., var, .., .., ..])
        .iter()
        .fold(0.0_f64, |m, v| m.max(v.abs()))
}

/// Min and max of a variable over all boxes and points.
fn range(boxes: &Boxes, name: &str) -> (f64, f64) {
    let var = boxes.var_index(name).expect("variable");
    boxes
        .data
        .slice(ndarray::s![.., var, .., .., ..])
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| {
            (lo.min(v), hi.max(v))
        })
}

const GRTL1: &str = "grtl/ydata_level0_step0001_reduced.dat";
const RANDOM: &str = "random_state/random_state.dat";

#[test]
fn grtl_file_matches_raw_bytes_at_documented_offsets() {
    let path = data_file(GRTL1);
    let bytes = fs::read(&path).expect("read raw");
    assert_eq!(bytes.len(), 3_276_800);
    let boxes = grtl::read(&path, 16).expect("read grtl file");
    assert_eq!(boxes.data.shape(), &[4, 25, 16, 16, 16]);
    assert_eq!(boxes.vars, CCZ4_VARS.to_vec());
    assert!(boxes.data.is_standard_layout());

    // A few entries spelled out: first and last value of the file, and points where x, y and
    // z all differ (so a transposed axis would show).
    let first = f64::from_le_bytes(bytes[..8].try_into().unwrap());
    assert_eq!(boxes.data[[0, 0, 0, 0, 0]].to_bits(), first.to_bits());
    let last = f64::from_le_bytes(bytes[bytes.len() - 8..].try_into().unwrap());
    assert_eq!(boxes.data[[3, 24, 15, 15, 15]].to_bits(), last.to_bits());
    for &(b, x, y, z, v) in &[
        (0, 1, 0, 0, 0),
        (0, 0, 1, 0, 0),
        (0, 0, 0, 1, 0),
        (2, 3, 7, 11, 9),
        (1, 15, 0, 4, 5),
        (3, 2, 13, 6, 17),
    ] {
        let want = raw_at(&bytes, 16, 25, b, x, y, z, v);
        assert_eq!(
            boxes.data[[b, v, x, y, z]].to_bits(),
            want.to_bits(),
            "entry (box {b}, x {x}, y {y}, z {z}, var {v})"
        );
    }
    // x is the fastest point index in the file: the second point's chi is at byte 8*25.
    let second_point_chi = f64::from_le_bytes(bytes[200..208].try_into().unwrap());
    assert_eq!(
        boxes.data[[0, 0, 1, 0, 0]].to_bits(),
        second_point_chi.to_bits()
    );

    // Every entry.
    for ((b, v, x, y, z), &got) in boxes.data.indexed_iter() {
        assert_eq!(
            got.to_bits(),
            raw_at(&bytes, 16, 25, b, x, y, z, v).to_bits()
        );
    }

    // Statistics of grtl_meta.json (max |value| per variable is exact).
    let m = meta("grtl/grtl_meta.json");
    let text = fs::read_to_string(data_file("grtl/grtl_meta.json")).unwrap();
    let file_key = "ydata_level0_step0001_reduced.dat";
    let fm = &m["files"][file_key];
    assert_eq!(fm["boxes"].as_u64(), Some(4));
    for (i, name) in CCZ4_VARS.iter().enumerate() {
        let want = exact(&text, &["files", file_key, "max_abs_per_var", name])[0];
        assert!((want - f(&fm["max_abs_per_var"][name])).abs() <= 2.0 * f64::EPSILON * want);
        assert_eq!(max_abs(&boxes, i), want, "max |{name}|");
    }
    let chi_neg = boxes
        .field(0, 0)
        .iter()
        .chain(boxes.field(1, 0).iter())
        .chain(boxes.field(2, 0).iter())
        .chain(boxes.field(3, 0).iter())
        .filter(|&&c| c < 0.0)
        .count();
    assert_eq!(chi_neg as f64 / 16384.0, f(&fm["chi_negative_fraction"]));
    let (lo, hi) = range(&boxes, "lapse");
    assert_eq!(
        [lo, hi],
        [f(&fm["lapse_range"][0]), f(&fm["lapse_range"][1])]
    );
    assert!(boxes.field(2, 14).iter().all(|&t| t == 0.0), "Theta is 0");
}

#[test]
fn write_then_read_is_bit_for_bit() {
    let dir = scratch("roundtrip");
    // The real file: written back byte-identical.
    let src = data_file(GRTL1);
    let boxes = grtl::read(&src, 16).expect("read");
    let out = dir.join("copy.dat");
    grtl::write(&out, &boxes).expect("write");
    assert_eq!(fs::read(&out).unwrap(), fs::read(&src).unwrap());
    let again = grtl::read(&out, 16).expect("read back");
    assert_eq!(again.vars, boxes.vars);
    assert!(again
        .data
        .iter()
        .zip(boxes.data.iter())
        .all(|(a, b)| a.to_bits() == b.to_bits()));

    // Special values and a non-CCZ4 variable list (25 + phi, Pi), 3 boxes of 5^3, written over
    // the existing file (atomic replace).
    let mut vars: Vec<&str> = CCZ4_VARS.to_vec();
    vars.extend(["phi", "Pi"]);
    let specials = [
        -0.0,
        f64::MIN_POSITIVE / 4.0, // subnormal
        f64::MAX,
        f64::from_bits(0x7ff8_0000_dead_beef), // NaN with a payload
        f64::NEG_INFINITY,
        1.0 / 3.0,
    ];
    let data = Array5::from_shape_fn((3, 27, 5, 5, 5), |(b, v, x, y, z)| {
        let k = (((b * 27 + v) * 5 + x) * 5 + y) * 5 + z;
        if k % 97 == 0 {
            specials[(k / 97) % specials.len()]
        } else {
            k as f64 * 1e-3 - 7.0
        }
    });
    let boxes = Boxes::new(data, vars.iter().map(|s| s.to_string()).collect()).unwrap();
    grtl::write(&out, &boxes).expect("overwrite");
    let bytes = fs::read(&out).unwrap();
    assert_eq!(bytes.len(), 3 * 125 * 27 * 8);
    for ((b, v, x, y, z), &want) in boxes.data.indexed_iter() {
        assert_eq!(
            raw_at(&bytes, 5, 27, b, x, y, z, v).to_bits(),
            want.to_bits()
        );
    }
    let again = grtl::read_with_vars(&out, 5, &vars).expect("read 27 vars");
    assert_eq!(again.vars.len(), 27);
    assert_eq!(again.var_index("Pi"), Some(26));
    assert!(again
        .data
        .iter()
        .zip(boxes.data.iter())
        .all(|(a, b)| a.to_bits() == b.to_bits()));

    // A non-standard-layout array is written by its logical indices.
    let mut t = boxes.clone();
    let fortran = Array5::from_shape_vec(
        boxes.data.raw_dim().f(),
        boxes.data.t().iter().copied().collect(),
    )
    .unwrap();
    assert!(fortran
        .iter()
        .zip(boxes.data.iter())
        .all(|(a, b)| a.to_bits() == b.to_bits()));
    assert!(!fortran.is_standard_layout());
    t.data = fortran;
    let out2 = dir.join("fortran.dat");
    grtl::write(&out2, &t).expect("write fortran-layout data");
    assert_eq!(fs::read(&out2).unwrap(), bytes);

    // Only the written files remain: no temporary files left behind.
    assert_eq!(listing(&dir), ["copy.dat", "fortran.dat"]);
}

#[test]
fn random_state_matches_its_meta_statistics() {
    let path = data_file(RANDOM);
    let bytes = fs::read(&path).unwrap();
    let boxes = grtl::read(&path, 16).expect("read random state");
    assert_eq!(boxes.data.shape(), &[2, 25, 16, 16, 16]);
    for &(b, x, y, z, v) in &[
        (0, 0, 0, 0, 0),
        (1, 15, 15, 15, 24),
        (1, 4, 9, 2, 7),
        (0, 11, 3, 14, 20),
    ] {
        assert_eq!(
            boxes.data[[b, v, x, y, z]].to_bits(),
            raw_at(&bytes, 16, 25, b, x, y, z, v).to_bits()
        );
    }

    let m = meta("random_state/random_state_meta.json");
    let text = fs::read_to_string(data_file("random_state/random_state_meta.json")).unwrap();
    assert_eq!(m["boxes"].as_u64(), Some(2));
    assert_eq!(m["N"].as_u64(), Some(16));
    let stats = &m["stats"];
    for (i, name) in CCZ4_VARS.iter().enumerate() {
        let want = exact(&text, &["stats", "max_abs_per_var", name])[0];
        assert!((want - f(&stats["max_abs_per_var"][name])).abs() <= 2.0 * f64::EPSILON * want);
        assert_eq!(max_abs(&boxes, i), want, "max |{name}|");
    }
    let (lo, hi) = range(&boxes, "chi");
    assert_eq!(vec![lo, hi], exact(&text, &["stats", "chi_range"]));
    // The README's "chi in [0.351, 0.926]" is rounded to 3 digits (min 0.35063, max 0.92605).
    assert!(
        (lo - 0.351).abs() < 5e-4 && (hi - 0.926).abs() < 5e-4,
        "chi in [{lo}, {hi}]"
    );
    assert!(lo > 0.35 && hi < 0.927);
    let (lo, hi) = range(&boxes, "lapse");
    assert_eq!(vec![lo, hi], exact(&text, &["stats", "lapse_range"]));

    // det h = 1 to rounding (meta: max |det h - 1| = 7.8e-16, computed by NumPy).
    let mut max_det_err = 0.0_f64;
    for b in 0..2 {
        let h: Vec<_> = (1..=6).map(|v| boxes.field(b, v)).collect();
        for ((x, y, z), &h11) in h[0].indexed_iter() {
            let (h12, h13, h22, h23, h33) = (
                h[1][[x, y, z]],
                h[2][[x, y, z]],
                h[3][[x, y, z]],
                h[4][[x, y, z]],
                h[5][[x, y, z]],
            );
            let det = h11 * (h22 * h33 - h23 * h23) - h12 * (h12 * h33 - h23 * h13)
                + h13 * (h12 * h23 - h22 * h13);
            max_det_err = max_det_err.max((det - 1.0).abs());
        }
    }
    assert!(
        max_det_err <= 4.0 * f(&stats["max_abs_det_h_minus_1"]),
        "max |det h - 1| = {max_det_err}"
    );

    check_finite(&boxes, "random_state.dat").expect("finite");
    check_constraint_inputs(&boxes, "random_state.dat").expect("valid CCZ4 state");
}

#[test]
fn bad_files_give_errors_naming_the_file() {
    let dir = scratch("errors");

    // 100 bytes: not a multiple of one box.
    let p = dir.join("hundred_bytes.dat");
    fs::write(&p, [0_u8; 100]).unwrap();
    let e = grtl::read(&p, 16).unwrap_err();
    assert!(
        matches!(
            e,
            GrError::BadFileSize {
                size: 100,
                n: 16,
                vars: 25,
                box_bytes: 819_200,
                ..
            }
        ),
        "{e:?}"
    );
    assert!(e.to_string().contains("hundred_bytes.dat"), "{e}");

    // The right data with the wrong layout.
    let real = data_file(GRTL1);
    // (N = 8 would be accepted: 3 276 800 bytes are also 32 boxes of 8^3 points; the format
    // cannot tell.)
    for n in [15, 12] {
        let e = grtl::read(&real, n).unwrap_err();
        assert!(matches!(e, GrError::BadFileSize { .. }), "N = {n}: {e:?}");
        assert!(
            e.to_string().contains("ydata_level0_step0001_reduced.dat"),
            "{e}"
        );
    }
    let mut vars27: Vec<&str> = CCZ4_VARS.to_vec();
    vars27.extend(["phi", "Pi"]);
    let e = grtl::read_with_vars(&real, 16, &vars27).unwrap_err();
    assert!(matches!(e, GrError::BadFileSize { vars: 27, .. }), "{e:?}");

    // Empty file.
    let p = dir.join("empty.dat");
    fs::write(&p, []).unwrap();
    let e = grtl::read(&p, 16).unwrap_err();
    assert!(matches!(e, GrError::Io { .. }), "{e:?}");
    assert!(
        e.to_string().contains("empty.dat") && e.to_string().contains("empty"),
        "{e}"
    );

    // Missing file.
    let p = dir.join("no_such_file.dat");
    let e = grtl::read(&p, 16).unwrap_err();
    assert!(matches!(e, GrError::Io { .. }), "{e:?}");
    assert!(e.to_string().contains("no_such_file.dat"), "{e}");

    // Bad parameters.
    let e = grtl::read(&real, 0).unwrap_err();
    assert!(matches!(e, GrError::InvalidParameter { .. }), "{e:?}");
    assert!(
        e.to_string().contains("ydata_level0_step0001_reduced.dat"),
        "{e}"
    );
    let e = grtl::read(&real, usize::MAX).unwrap_err();
    assert!(matches!(e, GrError::InvalidParameter { .. }), "{e:?}");
    let e = grtl::read_with_vars(&real, 16, &[]).unwrap_err();
    assert!(matches!(e, GrError::InvalidParameter { .. }), "{e:?}");
    let e = grtl::read_with_vars(&real, 16, &["chi", "K", "chi"]).unwrap_err();
    assert!(e.to_string().contains("'chi'"), "{e}");

    // Writer errors.
    let mut b = Boxes::zeros_ccz4(1, 4);
    b.vars.pop();
    let e = grtl::write(&dir.join("mismatch.dat"), &b).unwrap_err();
    assert!(matches!(e, GrError::Shape { .. }), "{e:?}");
    let e = grtl::write(&dir.join("none.dat"), &Boxes::zeros_ccz4(0, 4)).unwrap_err();
    assert!(matches!(e, GrError::InvalidParameter { .. }), "{e:?}");
    let p = dir.join("missing_folder").join("out.dat");
    let e = grtl::write(&p, &Boxes::zeros_ccz4(1, 4)).unwrap_err();
    assert!(matches!(e, GrError::Io { .. }), "{e:?}");
    assert!(e.to_string().contains("out.dat"), "{e}");
    // Renaming over a non-empty folder fails: the folder is untouched and no temporary file
    // is left.
    let target = dir.join("a_folder");
    fs::create_dir(&target).unwrap();
    fs::write(target.join("keep"), b"x").unwrap();
    let e = grtl::write(&target, &Boxes::zeros_ccz4(1, 4)).unwrap_err();
    assert!(matches!(e, GrError::Io { .. }), "{e:?}");
    assert!(e.to_string().contains("a_folder"), "{e}");
    assert_eq!(fs::read(target.join("keep")).unwrap(), b"x");

    let before = listing(&dir);
    assert!(before.iter().all(|n| !n.contains(".tmp-")), "{before:?}");
}

#[test]
fn non_finite_values_are_reported_with_variable_and_point() {
    let mut boxes = grtl::read(&data_file(RANDOM), 16).unwrap();
    check_finite(&boxes, "clean").expect("finite");
    let h22 = boxes.var_index("h22").unwrap();
    boxes.data[[1, h22, 3, 5, 7]] = f64::NAN;
    boxes.data[[1, h22, 9, 9, 9]] = f64::INFINITY; // later in memory order
    let e = check_finite(&boxes, "random_state.dat").unwrap_err();
    match &e {
        GrError::NonFinite {
            origin,
            var,
            boxi,
            x,
            y,
            z,
            value,
        } => {
            assert_eq!(origin, "random_state.dat");
            assert_eq!(var, "h22");
            assert_eq!((*boxi, *x, *y, *z), (1, 3, 5, 7));
            assert!(value.is_nan());
        }
        other => panic!("expected NonFinite, got {other:?}"),
    }
    let msg = e.to_string();
    for part in ["random_state.dat", "'h22'", "box 1", "(3, 5, 7)", "NaN"] {
        assert!(msg.contains(part), "{msg} should contain {part}");
    }

    boxes.data[[1, h22, 3, 5, 7]] = 1.0;
    let chi = boxes.var_index("chi").unwrap();
    boxes.data[[0, chi, 15, 0, 2]] = f64::NEG_INFINITY;
    let e = check_finite(&boxes, "x").unwrap_err();
    assert!(
        matches!(&e, GrError::NonFinite { var, boxi: 0, x: 15, y: 0, z: 2, value, .. }
            if var == "chi" && *value == f64::NEG_INFINITY),
        "{e:?}"
    );

    // A NaN chi also fails the constraint-input check.
    let e = check_constraint_inputs(&boxes, "x").unwrap_err();
    assert!(
        matches!(
            e,
            GrError::BadState {
                boxi: 0,
                x: 15,
                y: 0,
                z: 2,
                ..
            }
        ),
        "{e:?}"
    );
    assert!(e.to_string().contains("chi = -inf"), "{e}");
}

#[test]
fn constraint_inputs_are_checked() {
    // The grtl/ data: chi < 0 at 93 % of the points, h nowhere positive definite.
    let boxes = grtl::read(&data_file(GRTL1), 16).unwrap();
    check_finite(&boxes, GRTL1).expect("finite");
    let e = check_constraint_inputs(&boxes, GRTL1).unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e, GrError::BadState { .. }), "{e:?}");
    assert!(msg.contains(GRTL1), "{msg}");
    assert!(msg.contains("chi"), "{msg}");
    let m = meta("grtl/grtl_meta.json");
    let fm = &m["files"]["ydata_level0_step0001_reduced.dat"];
    let neg = (f(&fm["chi_negative_fraction"]) * 16384.0) as usize;
    // No chi is exactly 0 here, so "chi <= 0" counts the negative ones.
    assert!(msg.contains(&format!("chi <= 0 at {neg} ")), "{msg}");
    assert_eq!(fm["points_with_h_positive_definite"].as_u64(), Some(0));
    assert!(
        msg.contains("h not positive definite at 16384 of 16384 points"),
        "{msg}"
    );

    // The first bad point and the counts, found independently.
    let (first, n_chi, n_h) = scan_constraint_inputs(&boxes);
    assert_eq!(n_chi, neg);
    assert_eq!(n_h, 16384);
    let (b0, x0, y0, z0) = first.expect("a bad point");
    assert!(
        matches!(e, GrError::BadState { boxi, x, y, z, .. } if (boxi, x, y, z) == (b0, x0, y0, z0)),
        "{e:?}"
    );

    // A valid state with one point whose metric is indefinite (chi fine there).
    let mut boxes = grtl::read(&data_file(RANDOM), 16).unwrap();
    let h12 = boxes.var_index("h12").unwrap();
    boxes.data[[1, h12, 2, 3, 4]] = 5.0; // h11 h22 - h12^2 < 0
    let e = check_constraint_inputs(&boxes, "modified").unwrap_err();
    assert_eq!(scan_constraint_inputs(&boxes), (Some((1, 2, 3, 4)), 0, 1));
    assert!(
        matches!(
            e,
            GrError::BadState {
                boxi: 1,
                x: 2,
                y: 3,
                z: 4,
                ..
            }
        ),
        "{e:?}"
    );
    let msg = e.to_string();
    assert!(
        msg.contains("not positive definite") && msg.contains("h12") && msg.contains('5'),
        "{msg}"
    );
    assert!(!msg.contains("is not > 0"), "chi is fine there: {msg}");
    assert!(
        msg.contains("chi <= 0 at 0 and h not positive definite at 1 of 8192 points"),
        "{msg}"
    );

    // Only chi and h are needed; other variables may be missing.
    let keep = [0, 1, 2, 3, 4, 5, 6];
    let small = Boxes::new(
        boxes.data.select(ndarray::Axis(1), &keep),
        keep.iter().map(|&i| CCZ4_VARS[i].to_string()).collect(),
    )
    .unwrap();
    assert!(matches!(
        check_constraint_inputs(&small, "seven vars"),
        Err(GrError::BadState { boxi: 1, .. })
    ));
    // Missing chi.
    let no_chi = Boxes::new(
        boxes.data.select(ndarray::Axis(1), &[1, 2, 3, 4, 5, 6, 7]),
        (1..8).map(|i| CCZ4_VARS[i].to_string()).collect(),
    )
    .unwrap();
    let e = check_constraint_inputs(&no_chi, "no chi").unwrap_err();
    assert!(
        matches!(&e, GrError::MissingField { kernel, field, .. }
            if kernel == "CCZ4 constraints" && field == "chi"),
        "{e:?}"
    );
    assert!(e.to_string().contains("h11, h12"), "{e}");
}

/// Independent scan for `check_constraint_inputs`: the first point (order box, x, y, z) with
/// chi <= 0 (or NaN) or h not positive definite (Sylvester, det by the rule of Sarrus), and
/// the number of points failing each condition.
#[allow(clippy::type_complexity)]
fn scan_constraint_inputs(boxes: &Boxes) -> (Option<(usize, usize, usize, usize)>, usize, usize) {
    let iv = |name: &str| boxes.var_index(name).expect("variable");
    let [c, a, b, d, e, g, k] = ["chi", "h11", "h12", "h13", "h22", "h23", "h33"].map(iv);
    let n = boxes.n();
    let (mut first, mut n_chi, mut n_h) = (None, 0, 0);
    for bi in 0..boxes.n_boxes() {
        for x in 0..n {
            for y in 0..n {
                for z in 0..n {
                    let at = |v: usize| boxes.data[[bi, v, x, y, z]];
                    let (chi, h11, h12, h13, h22, h23, h33) =
                        (at(c), at(a), at(b), at(d), at(e), at(g), at(k));
                    let det = h11 * h22 * h33 + 2.0 * h12 * h23 * h13
                        - h13 * h22 * h13
                        - h11 * h23 * h23
                        - h12 * h12 * h33;
                    let chi_good = chi > 0.0;
                    let h_good = h11 > 0.0 && h11 * h22 - h12 * h12 > 0.0 && det > 0.0;
                    n_chi += usize::from(!chi_good);
                    n_h += usize::from(!h_good);
                    if first.is_none() && !(chi_good && h_good) {
                        first = Some((bi, x, y, z));
                    }
                }
            }
        }
    }
    (first, n_chi, n_h)
}

/// Parses a `.npy` header by hand: (data offset, header text).
fn npy_header(bytes: &[u8]) -> (usize, String) {
    assert_eq!(&bytes[..6], b"\x93NUMPY");
    let (len, start) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 => (
            u32::from_le_bytes(bytes[8..12].try_into().unwrap()) as usize,
            12,
        ),
        v => panic!("npy version {v}"),
    };
    let text = String::from_utf8(bytes[start..start + len].to_vec()).unwrap();
    (start + len, text)
}

#[test]
fn npy_writers_put_the_variable_axis_last_in_c_order() {
    let dir = scratch("npy");
    // Each value encodes its (box, var, x, y, z); all extents differ.
    let (nb, nv, nx, ny, nz) = (2, 4, 3, 5, 6);
    let a = Array5::from_shape_fn((nb, nv, nx, ny, nz), |(b, v, x, y, z)| {
        (b * 10000 + v * 1000 + x * 100 + y * 10 + z) as f64
    });
    let p1 = dir.join("constraints.npy");
    let p2 = dir.join("gradient.npy");
    npy::write_interior_outputs(&p1, &a).expect("write outputs");
    npy::write_gradient(&p2, &a).expect("write gradient");
    for p in [&p1, &p2] {
        let r = npy::read_f64(p).expect("read npy");
        assert_eq!(r.shape(), &[nb, nx, ny, nz, nv]);
        for ((b, v, x, y, z), &want) in a.indexed_iter() {
            assert_eq!(r[[b, x, y, z, v]], want);
        }
        // On disk: `<f8`, C order, element [b, x, y, z, v] at flat index
        // (((b nx + x) ny + y) nz + z) nv + v.
        let bytes = fs::read(p).unwrap();
        let (off, header) = npy_header(&bytes);
        assert!(header.contains("'descr': '<f8'"), "{header}");
        assert!(header.contains("'fortran_order': False"), "{header}");
        assert!(header.contains("'shape': (2, 3, 5, 6, 4)"), "{header}");
        assert_eq!(off % 64, 0);
        assert_eq!(bytes.len(), off + 8 * a.len());
        for ((b, v, x, y, z), &want) in a.indexed_iter() {
            let k = (((b * nx + x) * ny + y) * nz + z) * nv + v;
            let got = f64::from_le_bytes(bytes[off + 8 * k..off + 8 * k + 8].try_into().unwrap());
            assert_eq!(got, want);
        }
    }
    // Overwrite works; no temporary files are left.
    npy::write_gradient(&p2, &(&a * 2.0)).expect("overwrite");
    assert_eq!(
        npy::read_f64(&p2).unwrap()[[1, 2, 4, 5, 3]],
        2.0 * a[[1, 3, 2, 4, 5]]
    );
    assert_eq!(listing(&dir), ["constraints.npy", "gradient.npy"]);

    // A NumPy-written file: shape and the documented offset 128 + 8k.
    let golden = data_file("random_state/random_state_constraints_evolved.npy");
    let g = npy::read_f64(&golden).expect("read golden");
    assert_eq!(g.shape(), &[2, 12, 12, 12, 4]);
    let bytes = fs::read(&golden).unwrap();
    assert_eq!(npy_header(&bytes).0, 128);
    let flat = g.as_standard_layout();
    let flat = flat.as_slice().unwrap();
    for k in [0, 1, 4, 777, flat.len() - 1] {
        let raw = f64::from_le_bytes(bytes[128 + 8 * k..136 + 8 * k].try_into().unwrap());
        assert_eq!(flat[k].to_bits(), raw.to_bits());
    }

    // Errors name the file.
    let e = npy::read_f64(&dir.join("absent.npy")).unwrap_err();
    assert!(
        matches!(e, GrError::Io { .. }) && e.to_string().contains("absent.npy"),
        "{e}"
    );
    let e = npy::read_f64(&data_file(GRTL1)).unwrap_err();
    assert!(
        matches!(e, GrError::Npy { .. }) && e.to_string().contains("ydata_level0"),
        "{e}"
    );
    let e = npy::write_gradient(&dir.join("nope").join("g.npy"), &a).unwrap_err();
    assert!(
        matches!(e, GrError::Io { .. }) && e.to_string().contains("g.npy"),
        "{e}"
    );
}

#[test]
fn select_vars_reorders_and_names_what_is_missing() {
    let data = Array5::from_shape_fn((2, 3, 2, 2, 2).f(), |(b, v, i, j, k)| {
        (100 * b + 10 * v + 4 * i + 2 * j + k) as f64
    });
    let boxes = Boxes::new(data, ["a", "b", "c"].map(String::from).to_vec()).unwrap();
    let picked = boxes.select_vars(&["c", "a"], "the test").unwrap();
    assert_eq!(picked.vars, ["c", "a"]);
    assert!(picked.data.is_standard_layout());
    assert_eq!(picked.data[[1, 0, 1, 0, 1]], boxes.data[[1, 2, 1, 0, 1]]);
    assert_eq!(picked.data[[0, 1, 0, 1, 1]], boxes.data[[0, 0, 0, 1, 1]]);
    let err = boxes.select_vars(&["a", "chi"], "the test").unwrap_err();
    assert!(
        matches!(&err, GrError::MissingField { kernel, field, .. } if kernel == "the test" && field == "chi"),
        "{err}"
    );
}
