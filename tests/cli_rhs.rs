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

/// A GRTeclyn plotfile as input: the right-hand side on its level's patches, and at cells
/// whose stencils lie inside the level, the value the box API gives on the 7³ points around
/// the cell read from the file by hand.
#[test]
fn rhs_of_a_plotfile_on_its_patches() {
    use gr_core::ccz4_rhs::{self, Formulation};
    use gr_core::{plotfile, Boxes, CCZ4_VARS};
    let input = data_dir().join("grteclyn/regression/plt00008");
    let dir = scratch("plotfile");
    let out = dir.join("rhs_plt");
    let o = gr(&[
        "rhs",
        s(&input),
        "--param",
        "shift_advec_coeff=1",
        "-o",
        s(&out),
    ]);
    let text = stdout(&o);
    assert!(o.status.success(), "{}\n{text}", stderr(&o));
    assert!(
        text.contains("level 0:") && text.contains("without a value (NaN)"),
        "{text}"
    );
    let h_in = plotfile::read(&input).unwrap();
    let h_out = plotfile::read(&out).unwrap();
    let names: Vec<String> = CCZ4_VARS.iter().map(|v| format!("rhs_{v}")).collect();
    assert_eq!(h_out.vars, names);
    let (lin, lout) = (&h_in.levels[0], &h_out.levels[0]);
    assert_eq!(lout.patches.len(), lin.patches.len());
    let vars: Vec<usize> = CCZ4_VARS
        .iter()
        .map(|v| h_in.var_index(v).unwrap())
        .collect();
    let mut checked = 0;
    for p in &lout.patches {
        let lo = p.bx.lo;
        // A few cells along the patch's diagonal.
        for k in [3i64, 5, 8] {
            let c = [lo[0] + k, lo[1] + k, lo[2] + k];
            let Some(v0) = p.get(0, c) else { continue };
            if v0.is_nan() {
                continue;
            }
            let data = ndarray::Array5::from_shape_fn((1, 25, 7, 7, 7), |(_, v, i, j, l)| {
                let q = [
                    c[0] + i as i64 - 3,
                    c[1] + j as i64 - 3,
                    c[2] + l as i64 - 3,
                ];
                lin.get(vars[v], q)
                    .expect("a valid cell's stencil lies in the level")
            });
            let b = Boxes::new(data, CCZ4_VARS.iter().map(|s| s.to_string()).collect()).unwrap();
            let ours = ccz4_rhs::rhs(&b, lin.dx, Formulation::Ccz4, &[("shift_advec_coeff", 1.0)])
                .unwrap();
            for v in 0..25 {
                let (a, e) = (p.get(v, c).unwrap(), ours[[0, v, 0, 0, 0]]);
                assert!(
                    (a - e).abs() <= 1e-12 * (1.0 + e.abs()),
                    "{} at {c:?}: {a} from the plotfile path, {e} from the box",
                    CCZ4_VARS[v]
                );
            }
            checked += 1;
        }
    }
    assert!(checked > 0, "no valid cell checked");
}
