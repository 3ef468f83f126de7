//! `gr constraints` and `gr loss` with `--device gpu`: the same files and summary as on the CPU
//! (f64 to a few ulps, f32 within the tolerances of `gr-core/tests/gpu.rs`), the adapter line,
//! and the errors. Runs on Mesa's lavapipe in CI (`WGPU_BACKEND=vulkan`); without an adapter
//! the tests fail with the error that says what to install.

#![cfg(feature = "gpu")]

use std::path::Path;

use gr_core::npy;
use ndarray::ArrayD;

#[path = "common/cli.rs"]
mod cli_support;
use cli_support::*;

/// The shared random state as a command-line argument.
fn random_state_arg() -> String {
    random_state().display().to_string()
}

/// Runs `gr` and returns its stdout, failing with its stderr.
fn ok(args: &[&str]) -> String {
    let o = gr(args);
    assert!(o.status.success(), "gr {args:?}: {}", stderr(&o));
    stdout(&o)
}

/// `max |a − b| / max |b|`.
fn rel_max(a: &ArrayD<f64>, b: &ArrayD<f64>) -> f64 {
    assert_eq!(a.shape(), b.shape());
    let d = a
        .iter()
        .zip(b)
        .fold(0.0_f64, |m, (x, y)| m.max((x - y).abs()));
    d / b.iter().fold(0.0_f64, |m, y| m.max(y.abs()))
}

/// The summary without the lines that differ by device (`device:`, timings, file names) and
/// with every number rounded to `digits` significant digits.
fn comparable(summary: &str, digits: usize) -> Vec<String> {
    summary
        .lines()
        .filter(|l| {
            !["device:", "kernel:", "time:", "wrote "]
                .iter()
                .any(|p| l.starts_with(p))
        })
        .map(|l| {
            l.split_whitespace()
                .map(|w| match w.trim_matches(['(', ')', ',']).parse::<f64>() {
                    Ok(v) if w.contains('e') => format!("{v:.*e}", digits - 1),
                    _ => w.to_string(),
                })
                .collect::<Vec<_>>()
                .join(" ")
        })
        .collect()
}

#[test]
fn constraints_on_the_gpu_match_the_cpu() {
    let dir = scratch("constraints");
    let (c, g, g32) = (
        dir.join("cpu.npy"),
        dir.join("gpu.npy"),
        dir.join("f32.npy"),
    );
    let base = [
        "constraints",
        &random_state_arg(),
        "--dx",
        "0.0625",
        "--ricci",
    ];
    for ricci in ["metric", "evolved"] {
        let args = |out: &Path, extra: &[&'static str]| {
            let mut v: Vec<String> = base.iter().map(|s| s.to_string()).collect();
            v.push(ricci.into());
            v.extend(["-o".into(), out.display().to_string()]);
            v.extend(extra.iter().map(|s| s.to_string()));
            v
        };
        let run = |v: Vec<String>| ok(&v.iter().map(String::as_str).collect::<Vec<_>>());
        let cpu = run(args(&c, &[]));
        let gpu = run(args(&g, &["--device", "gpu"]));
        let f32 = run(args(&g32, &["--device", "gpu", "--precision", "f32"]));
        let line = gpu
            .lines()
            .find(|l| l.starts_with("device: gpu (f64): "))
            .unwrap();
        assert!(
            line.contains("backend") && line.contains("f64: yes"),
            "{gpu}"
        );
        assert!(f32.contains("device: gpu (f32): "), "{f32}");
        assert_eq!(comparable(&cpu, 10), comparable(&gpu, 10), "{cpu}\n{gpu}");
        assert_eq!(comparable(&cpu, 3), comparable(&f32, 3), "{cpu}\n{f32}");
        let (c, g, g32) = (
            npy::read_f64(&c).unwrap(),
            npy::read_f64(&g).unwrap(),
            npy::read_f64(&g32).unwrap(),
        );
        let (e64, e32) = (rel_max(&g, &c), rel_max(&g32, &c));
        println!("{ricci}: constraints file, f64 {e64:e}, f32 {e32:e}");
        assert!(e64 <= 1e-13 && e32 <= 1e-4, "{e64:e} {e32:e}");
    }
}

#[test]
fn loss_and_gradient_on_the_gpu_match_the_cpu() {
    let dir = scratch("loss");
    let (c, g) = (dir.join("cpu.npy"), dir.join("gpu.npy"));
    let (cs, gs) = (c.display().to_string(), g.display().to_string());
    let rs = random_state_arg();
    let base = ["loss", &rs, "--dx", "0.0625", "--ricci", "evolved"];
    let cpu = ok(&[&base[..], &["--grad-out", &cs]].concat());
    let gpu = ok(&[&base[..], &["--grad-out", &gs, "--device", "gpu"]].concat());
    assert!(gpu.contains("device: gpu (f64): "), "{gpu}");
    assert_eq!(comparable(&cpu, 12), comparable(&gpu, 12), "{cpu}\n{gpu}");
    let e = rel_max(&npy::read_f64(&g).unwrap(), &npy::read_f64(&c).unwrap());
    println!("loss gradient file: f64 {e:e}");
    assert!(e <= 1e-13, "{e:e}");
}

#[test]
fn f32_on_the_cpu_is_an_error() {
    let o = gr(&[
        "loss",
        &random_state_arg(),
        "--dx",
        "0.0625",
        "--precision",
        "f32",
    ]);
    assert_eq!(o.status.code(), Some(1));
    let e = stderr(&o);
    assert!(
        e.contains("--precision") && e.contains("--device gpu"),
        "{e}"
    );
}
