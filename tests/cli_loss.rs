//! `gr loss` end to end: the golden loss and gradient of the shared random state
//! (`../shared/data/README.md` §4), the layout of the gradient file, the summary, `--help` and
//! the errors.

use std::fs;

use gr_core::{grtl, npy, Boxes};
use ndarray::s;

#[path = "common/cli.rs"]
mod cli_support;
use cli_support::*;

/// L of box 0 from the golden JSON.
fn golden_loss() -> f64 {
    let text = fs::read_to_string(data_dir().join("random_state/random_state_loss_box0.json"))
        .expect("golden loss json");
    // The crate has no JSON dependency: the entry is the line `"L": <number>,`.
    let line = text
        .lines()
        .find_map(|l| l.trim().strip_prefix("\"L\": "))
        .expect("no \"L\" entry");
    let l: f64 = line.trim_end_matches(',').parse().unwrap();
    assert_eq!(
        l.to_bits(),
        0x4087_3913_6187_70a5,
        "L does not match its hex form"
    );
    l
}

/// The golden gradient of box 0, (16, 16, 16, 25) with axes (x, y, z, var).
fn golden_grad() -> ndarray::ArrayD<f64> {
    let g = npy::read_f64(&data_dir().join("random_state/random_state_loss_grad_box0.npy"))
        .expect("golden gradient");
    assert_eq!(g.shape(), &[16, 16, 16, 25]);
    g
}

/// The per-box losses and the total from the summary.
fn parse_losses(text: &str) -> (Vec<f64>, f64) {
    let mut per_box = Vec::new();
    let mut total = None;
    for line in text.lines() {
        let w: Vec<&str> = line.split_whitespace().collect();
        if w.len() == 4 && w[0].parse::<usize>() == Ok(per_box.len()) {
            per_box.push(w[1].parse().unwrap());
        }
        if let Some(rest) = line.strip_prefix("total: L = ") {
            total = Some(rest.split_whitespace().next().unwrap().parse().unwrap());
        }
    }
    (
        per_box,
        total.unwrap_or_else(|| panic!("no total in\n{text}")),
    )
}

/// `max |a − b| / max |b|`.
fn rel_max<'a>(a: impl IntoIterator<Item = &'a f64>, b: impl IntoIterator<Item = &'a f64>) -> f64 {
    let (mut d, mut m) = (0.0_f64, 0.0_f64);
    for (x, y) in a.into_iter().zip(b) {
        d = d.max((x - y).abs());
        m = m.max(y.abs());
    }
    d / m
}

#[test]
fn two_boxes_give_the_golden_loss_and_gradient() {
    let dir = scratch("two");
    let g_path = dir.join("g.npy");
    let o = gr(&[
        "loss",
        s(&random_state()),
        "--dx",
        "0.0625",
        "--ricci",
        "evolved",
        "--grad-out",
        s(&g_path),
    ]);
    let text = stdout(&o);
    println!("{text}");
    assert!(o.status.success(), "{}", stderr(&o));
    let (per_box, total) = parse_losses(&text);
    assert_eq!(per_box.len(), 2, "{text}");
    let golden = golden_loss();
    let rel = ((per_box[0] - golden) / golden).abs();
    println!(
        "L(box 0) = {:?} vs golden {golden:?}: rel {rel:e}",
        per_box[0]
    );
    assert!(rel <= 1e-13, "{rel:e}");
    let mean = (per_box[0] + per_box[1]) / 2.0;
    assert!(((total - mean) / mean).abs() < 1e-15, "{total} vs {mean}");
    assert!(text.contains("loss of all boxes together"), "{text}");
    assert!(
        text.contains("all 3456 interior points of the 2 box(es)"),
        "{text}"
    );
    assert!(text.contains("shape (2, 16, 16, 16, 25), axes (box, x, y, z, variable)"));

    // The gradient of the total: box 0 is dL_0/d(box 0) / 2.
    let g = npy::read_f64(&g_path).unwrap();
    assert_eq!(g.shape(), &[2, 16, 16, 16, 25]);
    let g0 = g.slice(s![0, .., .., .., ..]).mapv(|v| 2.0 * v);
    let rel = rel_max(&g0, &golden_grad());
    println!("gradient of box 0 (x2) vs golden: max |g - golden| / max |golden| = {rel:e}");
    assert!(rel <= 1e-12, "{rel:e}");
    // The layout: variable last, in GRTL order; Theta (14) and lapse (18) get nothing.
    for v in [14, 18, 19, 20, 21, 22, 23, 24] {
        assert!(g.slice(s![.., .., .., .., v]).iter().all(|&x| x == 0.0));
    }
}

#[test]
fn one_box_gives_the_golden_gradient_directly() {
    let dir = scratch("one");
    let all = grtl::read(&random_state(), 16).unwrap();
    let box0 = Boxes::new(
        all.data.slice(s![0..1, .., .., .., ..]).to_owned(),
        all.vars.clone(),
    )
    .unwrap();
    let input = dir.join("box0.dat");
    grtl::write(&input, &box0).unwrap();
    let g_path = dir.join("g.npy");
    let o = gr(&[
        "loss",
        s(&input),
        "--dx",
        "0.0625",
        "--ricci",
        "evolved",
        "--grad-out",
        s(&g_path),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let (per_box, total) = parse_losses(&stdout(&o));
    assert_eq!(per_box.len(), 1);
    assert_eq!(per_box[0], total);
    assert!(((total - golden_loss()) / golden_loss()).abs() <= 1e-13);
    let g = npy::read_f64(&g_path).unwrap();
    assert_eq!(g.shape(), &[1, 16, 16, 16, 25]);
    let rel = rel_max(g.slice(s![0, .., .., .., ..]), &golden_grad());
    println!("one box: gradient vs golden {rel:e}");
    assert!(rel <= 1e-12, "{rel:e}");
    // The .npy header is the reference layout: C order float64, 128 bytes.
    let bytes = fs::read(&g_path).unwrap();
    assert_eq!(bytes.len(), 128 + 8 * 16 * 16 * 16 * 25);
    let header = String::from_utf8_lossy(&bytes[..128]);
    assert!(header.contains("'descr': '<f8'") && header.contains("'fortran_order': False"));
}

#[test]
fn ricci_defaults_to_metric_and_the_gradient_is_optional() {
    let o = gr(&["loss", s(&random_state()), "--dx", "0.0625"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = stdout(&o);
    assert!(text.contains("Ricci: metric"), "{text}");
    assert!(!text.contains("wrote"), "{text}");
    assert!(text.contains("time: loss in "), "{text}");
    let (per_box, total) = parse_losses(&text);
    assert_eq!(per_box.len(), 2);
    // The metric Ricci tensor gives another H, so another loss.
    assert!(((per_box[0] - golden_loss()) / golden_loss()).abs() > 1e-3);
    assert!(total > 0.0);
}

#[test]
fn help_documents_the_total_and_the_gradient_layout() {
    let o = gr(&["loss", "--help"]);
    assert!(o.status.success());
    let text = stdout(&o);
    for m in [
        "loss of all boxes together",
        "torch.mean(H*H) + torch.mean(M*M)",
        "(boxes, N, N, N, 25)",
        "(box, x, y, z, variable)",
        "--grad-out",
        "--ricci",
    ] {
        assert!(text.contains(m), "`{m}` missing in\n{text}");
    }
    let top = stdout(&gr(&["--help"]));
    assert!(top.contains("loss"), "{top}");
}

#[test]
fn errors_name_the_file_and_the_problem() {
    let dir = scratch("errors");
    let o = gr(&["loss", "no/such/file.dat", "--dx", "0.1"]);
    assert_failure(&o, &["no/such/file.dat"]);
    let o = gr(&[
        "loss",
        s(&random_state()),
        "--dx",
        "0.0625",
        "--box-size",
        "17",
    ]);
    assert_failure(&o, &["random_state.dat", "--box-size"]);
    // chi = 0 everywhere.
    let zeros = dir.join("zeros.dat");
    grtl::write(&zeros, &Boxes::zeros_ccz4(1, 8)).unwrap();
    let o = gr(&["loss", s(&zeros), "--dx", "0.1", "--box-size", "8"]);
    assert_failure(&o, &["zeros.dat", "chi", "box 0"]);
    // A gradient file in a folder that does not exist.
    let bad = dir.join("missing-folder/g.npy");
    let o = gr(&[
        "loss",
        s(&random_state()),
        "--dx",
        "0.0625",
        "--grad-out",
        s(&bad),
    ]);
    assert_failure(&o, &["cannot write", "g.npy"]);
    // Usage errors exit with 2 before anything runs.
    for args in [
        vec!["loss", "x.dat"],
        vec!["loss", "x.dat", "--dx", "0"],
        vec!["loss", "x.dat", "--dx", "nan"],
        vec!["loss", "x.dat", "--dx", "0.1", "--ricci", "other"],
        vec!["loss", "x.dat", "--dx", "0.1", "--box-size", "4"],
    ] {
        let o = gr(&args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
    }
}
