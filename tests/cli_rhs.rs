//! `gr rhs` end to end: GRTeclyn's right-hand side of the shared random state from the
//! command line, the summary, and its errors.

use gr_core::npy;

#[path = "common/cli.rs"]
mod cli_support;
use cli_support::*;

/// The parameters of `rhs/rhs_meta.json` (κ = 0 for BSSN).
fn params(bssn: bool) -> Vec<String> {
    let kappa = |v: &str| if bssn { "0".to_string() } else { v.to_string() };
    [
        ("kappa1", kappa("0.1")),
        ("kappa3", kappa("1")),
        ("shift_advec_coeff", "1".into()),
        ("sigma", "0.3".into()),
    ]
    .into_iter()
    .flat_map(|(n, v)| ["--param".to_string(), format!("{n}={v}")])
    .collect()
}

fn golden_case(formulation: &str) {
    let dir = scratch(formulation);
    let out = dir.join("rhs.npy");
    let mut args = vec![
        "rhs".to_string(),
        s(&random_state()).into(),
        "--dx".into(),
        "0.0625".into(),
        "--formulation".into(),
        formulation.into(),
        "-o".into(),
        s(&out).into(),
    ];
    args.extend(params(formulation == "bssn"));
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let o = gr(&args);
    let text = stdout(&o);
    assert!(o.status.success(), "{}\n{text}", stderr(&o));
    for needle in [
        "2 box(es) of 16^3 points",
        "sigma=0.3",
        "kernel: 2000 points",
        "device: cpu",
    ] {
        assert!(text.contains(needle), "`{needle}` missing in\n{text}");
    }
    let ours = npy::read_f64(&out).unwrap();
    let golden =
        npy::read_f64(&data_dir().join(format!("grteclyn/rhs/random_state_rhs_{formulation}.npy")))
            .unwrap();
    assert_eq!(ours.shape(), &[2, 10, 10, 10, 25]);
    assert_eq!(ours.shape(), golden.shape());
    for v in 0..25 {
        let (mut diff, mut scale) = (0.0_f64, 0.0_f64);
        for (x, y) in ours.iter().zip(golden.iter()).skip(v).step_by(25) {
            diff = diff.max((x - y).abs());
            scale = scale.max(y.abs());
        }
        assert!(
            diff <= 1e-12 * scale,
            "{formulation}: variable {v} differs by {diff:e} (max {scale:e})"
        );
    }
}

#[test]
fn ccz4_rhs_of_the_random_state_is_grteclyns() {
    golden_case("ccz4");
}

#[test]
fn bssn_rhs_of_the_random_state_is_grteclyns() {
    golden_case("bssn");
}

#[test]
fn bad_parameters_and_boxes_are_errors() {
    let rs = random_state();
    let o = gr(&["rhs", s(&rs), "--dx", "0.0625", "--param", "kappa4=1"]);
    assert_failure(&o, &["right-hand side", "random_state.dat", "kappa4"]);
    // 16³ boxes read as 15³: the file size does not match, and the error says so.
    let o = gr(&["rhs", s(&rs), "--dx", "0.0625", "--box-size", "15"]);
    assert_failure(&o, &["random_state.dat"]);
    let o = gr(&["rhs", s(&rs), "--dx", "0.0625", "--box-size", "6"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("3 ghost points"), "{}", stderr(&o));
}
