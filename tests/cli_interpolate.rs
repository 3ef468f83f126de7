//! `gr interpolate` end to end: the PyInterpX goldens of the shared random state
//! (`../shared/data/README.md` §5) through the binary and the library function, the layout of
//! the output file, the summary line and the errors.

use std::process::{Command, Output};

use gr_core::interp::Method;
use gr_core::npy;
use gr_examples::cli::interpolate::{self, InterpolateArgs, MethodArg, WeightsArg};
use ndarray::{s, ArrayD};

#[path = "common/cli.rs"]
mod cli_support;
use cli_support::*;

/// Runs `gr interpolate ARGS`.
fn gr(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_gr"))
        .arg("interpolate")
        .args(args)
        .output()
        .expect("cannot run the gr binary")
}

/// The golden of box 0, (25, 22, 22, 22) with axes (var, x, y, z).
fn golden(align: bool, exact: bool) -> ArrayD<f64> {
    let name = format!(
        "random_state/random_state_interp_f2_align{}{}.npy",
        if align { "True" } else { "False" },
        if exact { "_exactweights" } else { "" }
    );
    npy::read_f64(&data_dir().join(name)).unwrap()
}

/// max |a − b| / max |b|.
fn rel_diff(a: &ArrayD<f64>, b: &ArrayD<f64>) -> f64 {
    assert_eq!(a.shape(), b.shape());
    let d = a
        .iter()
        .zip(b)
        .fold(0.0_f64, |m, (x, y)| m.max((x - y).abs()));
    d / b.iter().fold(0.0_f64, |m, y| m.max(y.abs()))
}

/// Box 0 of an output file (boxes, x, y, z, var) with its axes put in the golden's order
/// (var, x, y, z).
fn box0_var_first(out: &ArrayD<f64>) -> ArrayD<f64> {
    out.slice(s![0, .., .., .., ..])
        .permuted_axes([3, 0, 1, 2])
        .to_owned()
        .into_dyn()
}

#[test]
fn binary_reproduces_the_goldens() {
    let dir = scratch("goldens");
    for align in [false, true] {
        for (weights, exact, tol) in [("pyinterpx", false, 1e-14), ("exact", true, 1e-12)] {
            let out = dir.join(format!("f2_{align}_{weights}.npy"));
            let mut args = vec![
                s(&random_state()).to_string(),
                "--factor".into(),
                "2".into(),
                "--weights".into(),
                weights.into(),
                "-o".into(),
                s(&out).into(),
            ];
            if align {
                args.push("--align-corners".into());
            }
            let args: Vec<&str> = args.iter().map(String::as_str).collect();
            let o = gr(&args);
            let stdout = String::from_utf8_lossy(&o.stdout);
            assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
            assert_eq!(stdout.lines().count(), 1, "{stdout}");
            assert!(
                stdout.contains("2 box(es) of 16^3 -> 22^3 points")
                    && stdout.contains("shape (2, 22, 22, 22, 25), axes (box, x, y, z, variable)"),
                "{stdout}"
            );
            let a = npy::read_f64(&out).unwrap();
            assert_eq!(a.shape(), &[2, 22, 22, 22, 25]);
            let d = rel_diff(&box0_var_first(&a), &golden(align, exact));
            assert!(d < tol, "align {align} {weights}: {d:e}");
        }
    }
}

#[test]
fn library_function_and_other_methods() {
    let dir = scratch("library");
    let out = dir.join("lagrange4_f4.npy");
    let args = InterpolateArgs {
        input: random_state(),
        format: None,
        levels: Vec::new(),
        factor: 4,
        align_corners: true,
        weights: None,
        method: MethodArg::Lagrange4,
        box_size: 16,
        output: out.clone(),
    };
    let mut text = Vec::new();
    let report = interpolate::run_boxes(&args, &mut text).unwrap();
    assert_eq!(report.method, Method::Lagrange4);
    assert_eq!((report.boxes, report.n, report.n_out), (2, 16, 44));
    let a = npy::read_f64(&out).unwrap();
    assert_eq!(a.shape(), &[2, 44, 44, 44, 25]);
    // Lagrange weights at the coarse points are [0, 1, 0, 0]: the input comes back exactly.
    let input = gr_core::grtl::read(&random_state(), 16).unwrap();
    for v in [0, 7, 24] {
        let fine = a.slice(s![.., ..;4, ..;4, ..;4, v]);
        let coarse = input.data.slice(s![.., v, 2..13, 2..13, 2..13]);
        assert_eq!(fine, coarse, "variable {v}");
    }
    assert!(String::from_utf8(text).unwrap().contains("lagrange4"));
}

fn expect_failure(args: &[&str], needles: &[&str]) {
    let o = gr(args);
    assert_eq!(o.status.code(), Some(1), "{args:?}");
    let err = String::from_utf8_lossy(&o.stderr);
    for n in needles {
        assert!(err.contains(n), "{args:?}: `{n}` not in\n{err}");
    }
}

#[test]
fn errors() {
    let dir = scratch("errors");
    let out = dir.join("out.npy");
    let input = random_state();
    let (i, o) = (s(&input), s(&out));
    expect_failure(
        &[i, "--factor", "3", "-o", o],
        &[
            "cannot interpolate",
            i,
            "3; the supported factors are 2 and 4",
        ],
    );
    expect_failure(
        &[i, "--factor", "2", "--box-size", "5", "-o", o],
        &[
            "cannot interpolate",
            i,
            "(boxes, variables, N, N, N) with N >= 6",
        ],
    );
    expect_failure(
        &[
            i,
            "--factor",
            "2",
            "--method",
            "lagrange4",
            "--weights",
            "exact",
            "-o",
            o,
        ],
        &["--weights", "least-squares only"],
    );
    expect_failure(
        &[i, "--factor", "2", "--box-size", "15", "-o", o],
        &["cannot read the GRTL box file", "is --box-size right?"],
    );
    let missing = dir.join("missing/out.npy");
    expect_failure(
        &[i, "--factor", "2", "-o", s(&missing)],
        &["cannot write", s(&missing)],
    );
    assert!(!out.exists(), "an output file was left behind");
    // Usage errors exit with clap's code 2.
    assert_eq!(gr(&[i, "--factor", "2"]).status.code(), Some(2));
    assert_eq!(
        gr(&[i, "--factor", "2", "--weights", "float32", "-o", o])
            .status
            .code(),
        Some(2)
    );
    // `--weights pyinterpx` is the spelling.
    let args = InterpolateArgs {
        input: input.clone(),
        format: None,
        levels: Vec::new(),
        factor: 2,
        align_corners: false,
        weights: Some(WeightsArg::PyInterpX),
        method: MethodArg::LeastSquares,
        box_size: 16,
        output: out.clone(),
    };
    assert!(args.method().is_ok());
}

#[test]
fn levels_of_a_plotfile_interpolated_onto_a_finer_grid() {
    let dir = scratch("levels");
    let input = data_dir().join("grteclyn/regression_amr/plt00008");
    let out = dir.join("fine");
    let o = gr(&[
        s(&input),
        "--factor",
        "2",
        "--method",
        "lagrange4",
        "--level",
        "0",
        "-o",
        s(&out),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stdout(&o).contains("level 0: dx 0.25 -> 0.125"),
        "{}",
        stdout(&o)
    );
    let fine = gr_core::plotfile::read(&out).unwrap();
    let coarse = gr_core::plotfile::read(&input).unwrap();
    assert_eq!(fine.levels.len(), 1);
    assert_eq!(fine.levels[0].dx, 0.125);
    assert_eq!(fine.levels[0].domain, coarse.levels[0].domain.refine(2));
    // Where level 1 of the file holds the simulation's own fine data, the interpolated level 0
    // is close to it for the smooth lapse (4th-order interpolation of a smooth field; the
    // punctures sit in level 1, the lapse is smooth there at this resolution).
    let lapse = coarse.var_index("lapse").unwrap();
    let (mut compared, mut worst) = (0, 0.0_f64);
    for p in &coarse.levels[1].patches {
        for ((v, i, j, k), &truth) in p.data.indexed_iter() {
            if v != lapse {
                continue;
            }
            let cell = [
                p.bx.lo[0] + i as i64,
                p.bx.lo[1] + j as i64,
                p.bx.lo[2] + k as i64,
            ];
            let Some(mine) = fine.levels[0].get(lapse, cell) else {
                continue;
            };
            if mine.is_nan() {
                continue;
            }
            compared += 1;
            worst = worst.max((mine - truth).abs());
        }
    }
    assert!(compared > 1000, "{compared}");
    assert!(
        worst < 0.05,
        "max |interpolated - simulated lapse| = {worst}"
    );
}
