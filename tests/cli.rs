//! The `gr` binary end to end: golden constraints of the shared random state, the summary,
//! error exits, `--help`, `gr generate` and `gr demo`.

use std::path::Path;

use gr_core::{grtl, npy, Boxes};

#[path = "common/cli.rs"]
mod cli_support;
use cli_support::*;

/// Parses the line `kernel: <points> points in <seconds> s = <rate> points/s`.
fn kernel_line(out: &str) -> (usize, f64, f64) {
    let line = out
        .lines()
        .find(|l| l.starts_with("kernel: "))
        .unwrap_or_else(|| panic!("no `kernel:` line in\n{out}"));
    let w: Vec<&str> = line.split_whitespace().collect();
    assert_eq!(w.len(), 9, "{line}");
    assert_eq!(
        (w[0], w[2], w[3], w[5], w[6], w[8]),
        ("kernel:", "points", "in", "s", "=", "points/s"),
        "{line}"
    );
    let points = w[1].parse().unwrap();
    let secs: f64 = w[4].parse().unwrap();
    let rate: f64 = w[7].parse().unwrap();
    assert!(secs >= 0.0 && rate > 0.0, "{line}");
    (points, secs, rate)
}

/// Max-norm relative difference per component of two (box, x, y, z, 4) arrays.
fn compare_to_golden(ours: &Path, golden: &Path) {
    let a = npy::read_f64(ours).unwrap();
    let b = npy::read_f64(golden).unwrap();
    assert_eq!(a.shape(), &[2, 12, 12, 12, 4]);
    assert_eq!(a.shape(), b.shape());
    for c in 0..4 {
        let (mut diff, mut scale) = (0.0_f64, 0.0_f64);
        for (x, y) in a.iter().zip(b.iter()).skip(c).step_by(4) {
            diff = diff.max((x - y).abs());
            scale = scale.max(y.abs());
        }
        let rel = diff / scale;
        println!("{}: component {c}: max rel diff {rel:e}", golden.display());
        assert!(rel <= 1e-10, "component {c}: relative difference {rel:e}");
    }
}

fn golden_case(ricci: &str) {
    let dir = scratch(&format!("golden-{ricci}"));
    let out = dir.join("tmp.npy");
    let o = gr(&[
        "constraints",
        s(&random_state()),
        "--dx",
        "0.0625",
        "--ricci",
        ricci,
        "-o",
        s(&out),
    ]);
    let text = stdout(&o);
    println!("{text}");
    assert!(o.status.success(), "{}", stderr(&o));
    let golden = data_dir().join(format!("random_state/random_state_constraints_{ricci}.npy"));
    compare_to_golden(&out, &golden);
    let (points, _, _) = kernel_line(&text);
    assert_eq!(points, 2 * 12 * 12 * 12);
    assert!(text.contains("sqrt(mean of squares"), "{text}");
    for h in ["rms(H)", "max|H|", "rms(M3)", "max|M3|"] {
        assert!(text.contains(h), "{h} missing in\n{text}");
    }
    // One row per box.
    let rows = text
        .lines()
        .filter(|l| l.trim_start().starts_with("0 ") || l.trim_start().starts_with("1 "))
        .count();
    assert_eq!(rows, 2, "{text}");
}

#[test]
fn random_state_evolved_matches_golden() {
    golden_case("evolved");
}

#[test]
fn random_state_metric_matches_golden() {
    golden_case("metric");
}

#[test]
fn ricci_defaults_to_metric_and_output_is_optional() {
    let o = gr(&["constraints", s(&random_state()), "--dx", "0.0625"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = stdout(&o);
    assert!(text.contains("Ricci: metric"), "{text}");
    assert!(!text.contains("wrote"), "{text}");
    kernel_line(&text);
}

/// `GR_SIMD` forces the CPU executor's SIMD path: the `device:` line names it, the values do not
/// change, and a name that is no path is an error naming the variable.
#[test]
fn gr_simd_chooses_the_path_and_the_device_line_names_it() {
    let run = |simd: &str| {
        std::process::Command::new(env!("CARGO_BIN_EXE_gr"))
            .args(["constraints", s(&random_state()), "--dx", "0.0625"])
            .env("GR_SIMD", simd)
            .output()
            .unwrap()
    };
    // The rows of the norm table: one per box, and `all`.
    let norms = |text: &str| -> Vec<String> {
        let rows: Vec<String> = text
            .lines()
            .filter(|l| {
                let l = l.trim_start();
                l.starts_with(|c: char| c.is_ascii_digit()) || l.starts_with("all ")
            })
            .map(str::to_owned)
            .collect();
        assert_eq!(rows.len(), 3, "{text}");
        rows
    };
    let portable = run("portable");
    assert!(portable.status.success(), "{}", stderr(&portable));
    let text = stdout(&portable);
    assert!(text.contains("device: cpu (f64, portable,"), "{text}");
    for path in gr_core::SimdPath::available() {
        let o = run(path.name());
        assert!(o.status.success(), "{}", stderr(&o));
        let t = stdout(&o);
        assert!(t.contains(&format!("device: cpu (f64, {path},")), "{t}");
        assert_eq!(norms(&t), norms(&text), "{path} against portable");
    }
    assert_failure(&run("sse9"), &["GR_SIMD=sse9", "avx512, avx2, portable"]);
}

#[test]
fn nonexistent_file_is_an_error_naming_it() {
    let o = gr(&["constraints", "no/such/file.dat", "--dx", "0.1"]);
    assert_failure(&o, &["no/such/file.dat"]);
}

#[test]
fn wrong_box_size_is_an_error_naming_the_file() {
    let o = gr(&[
        "constraints",
        s(&random_state()),
        "--dx",
        "0.0625",
        "--box-size",
        "17",
    ]);
    assert_failure(&o, &["random_state.dat", "--box-size"]);
}

#[test]
fn invalid_states_are_errors_naming_file_and_point() {
    let dir = scratch("invalid");
    // chi = 0 everywhere (all-zero boxes).
    let zeros = dir.join("zeros.dat");
    grtl::write(&zeros, &Boxes::zeros_ccz4(1, 8)).unwrap();
    let o = gr(&["constraints", s(&zeros), "--dx", "0.1", "--box-size", "8"]);
    assert_failure(&o, &["zeros.dat", "chi", "box 0"]);
    // A NaN.
    let mut b = grtl::read(&random_state(), 16).unwrap();
    b.data[[1, 7, 3, 4, 5]] = f64::NAN;
    let nan = dir.join("nan.dat");
    grtl::write(&nan, &b).unwrap();
    let o = gr(&["constraints", s(&nan), "--dx", "0.0625"]);
    assert_failure(&o, &["nan.dat", "'K'", "box 1", "(3, 4, 5)"]);
}

#[test]
fn unwritable_output_is_an_error_naming_it() {
    let dir = scratch("unwritable");
    let out = dir.join("missing-folder/out.npy");
    let o = gr(&[
        "constraints",
        s(&random_state()),
        "--dx",
        "0.0625",
        "-o",
        s(&out),
    ]);
    assert_failure(&o, &["cannot write", "out.npy"]);
}

#[test]
fn usage_errors_exit_with_2() {
    for args in [
        vec!["constraints", "x.dat"],
        vec!["constraints", "x.dat", "--dx", "0"],
        vec!["constraints", "x.dat", "--dx=-1"],
        vec!["constraints", "x.dat", "--dx", "0.1", "--box-size", "4"],
        vec!["constraints", "x.dat", "--dx", "0.1", "--ricci", "bogus"],
        vec!["generate", "schwarzschild"],
        vec![
            "generate",
            "schwarzschild",
            "-o",
            "x.dat",
            "--centre",
            "1,2",
        ],
        vec!["frobnicate"],
    ] {
        let o = gr(&args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
    }
}

#[test]
fn help_explains_the_output_axes() {
    for args in [
        vec!["--help"],
        vec!["constraints", "--help"],
        vec!["help", "constraints"],
    ] {
        let o = gr(&args);
        assert_eq!(o.status.code(), Some(0), "{args:?}");
        let text = stdout(&o);
        assert!(
            text.contains("axes (box, x, y, z, [H, M1, M2, M3])"),
            "{args:?}:\n{text}"
        );
        assert!(text.contains("kernel: <points> points in"), "{text}");
    }
    let o = gr(&["constraints", "--help"]);
    let text = stdout(&o);
    for opt in [
        "--dx",
        "--box-size",
        "--ricci",
        "--output",
        "evolved",
        "metric",
    ] {
        assert!(text.contains(opt), "{opt} missing:\n{text}");
    }
}

#[test]
fn generate_schwarzschild_writes_a_state_that_nearly_solves_the_constraints() {
    let dir = scratch("generate");
    let out = dir.join("bh.dat");
    let o = gr(&[
        "generate",
        "schwarzschild",
        "-o",
        s(&out),
        "--mass",
        "0.5",
        "--dx",
        "0.05",
        "--box-size",
        "12",
        "--boxes",
        "3",
        "--centre",
        "-1,2,0.5",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = stdout(&o);
    assert!(text.contains("3 box(es) of 12^3 points"), "{text}");
    let b = grtl::read(&out, 12).unwrap();
    assert_eq!(b.n_boxes(), 3);
    // chi < 1 around a black hole, and the boxes are outside the horizon (r >= 2M = 1).
    let chi = b.var_index("chi").unwrap();
    assert!(b
        .data
        .index_axis(ndarray::Axis(1), chi)
        .iter()
        .all(|&c| c > 0.0 && c < 1.0));
    let npy_out = dir.join("bh.npy");
    let o = gr(&[
        "constraints",
        s(&out),
        "--dx",
        "0.05",
        "--box-size",
        "12",
        "-o",
        s(&npy_out),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let c = npy::read_f64(&npy_out).unwrap();
    assert_eq!(c.shape(), &[3, 8, 8, 8, 4]);
    let max = c.iter().fold(0.0_f64, |a, v| a.max(v.abs()));
    assert!(max < 1e-3, "max |constraint| = {max:e}");
}

#[test]
fn demo_runs_and_prints_the_summary() {
    let dir = scratch("demo");
    let out_dir = dir.join("out");
    let o = gr(&["demo", "--out-dir", s(&out_dir)]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = stdout(&o);
    println!("{text}");
    assert!(text.contains("rms(H)"), "{text}");
    assert!(text.contains("Schwarzschild"), "{text}");
    let (points, _, _) = kernel_line(&text);
    assert_eq!(points, 2 * 12 * 12 * 12);
    assert!(out_dir.join("schwarzschild.dat").is_file());
    let c = npy::read_f64(&out_dir.join("schwarzschild_constraints.npy")).unwrap();
    assert_eq!(c.shape(), &[2, 12, 12, 12, 4]);
    // Exact data: only truncation error is left.
    let max = c.iter().fold(0.0_f64, |a, v| a.max(v.abs()));
    assert!(max > 0.0 && max < 1e-3, "max |constraint| = {max:e}");
}
