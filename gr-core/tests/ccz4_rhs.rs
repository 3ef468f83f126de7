//! The CCZ4 and BSSN right-hand sides of the DSL against GRTeclyn's own
//! (`shared/data/grteclyn/rhs/`: `CCZ4RHS<MovingPunctureGauge, FourthOrderDerivatives>::compute`
//! on `random_state.dat`, advection and dissipation on), pointwise, every variable.

use gr_core::ccz4_rhs::{self, Formulation};
use gr_core::{grtl, npy, Boxes, CCZ4_VARS};
use ndarray::{Array5, ArrayD, Axis};

const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data/");

/// The parameters of `rhs_meta.json` (both formulations: BSSN has κ = 0).
fn params(formulation: Formulation) -> Vec<(&'static str, f64)> {
    let kappa = |v: f64| {
        if formulation == Formulation::Ccz4 {
            v
        } else {
            0.0
        }
    };
    vec![
        ("kappa1", kappa(0.1)),
        ("kappa2", 0.0),
        ("kappa3", kappa(1.0)),
        ("covariantZ4", 1.0),
        ("lapse_advec_coeff", 1.0),
        ("lapse_power", 1.0),
        ("lapse_coeff", 2.0),
        ("shift_Gamma_coeff", 0.75),
        ("shift_advec_coeff", 1.0),
        ("eta", 1.0),
        ("sigma", 0.3),
        ("cosmological_constant", 0.0),
    ]
}

fn random_state() -> Boxes {
    grtl::read(
        std::path::Path::new(&format!("{DATA}random_state/random_state.dat")),
        16,
    )
    .unwrap()
}

/// Per variable, max |ours − golden| / max |golden| (ours: axes box, variable, x, y, z; the
/// golden: box, x, y, z, variable), and the golden's max |rhs|.
fn rel_errors(ours: &Array5<f64>, golden: &ArrayD<f64>) -> Vec<(f64, f64)> {
    let g = golden
        .view()
        .permuted_axes(ndarray::IxDyn(&[0, 4, 1, 2, 3]));
    assert_eq!(ours.shape(), g.shape(), "shape of the right-hand side");
    (0..ours.shape()[1])
        .map(|v| {
            let (o, gv) = (ours.index_axis(Axis(1), v), g.index_axis(Axis(1), v));
            let num = o
                .iter()
                .zip(gv.iter())
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            let den = gv.iter().map(|b| b.abs()).fold(0.0, f64::max);
            (num / den, den)
        })
        .collect()
}

fn check(formulation: Formulation, golden: &str) {
    let boxes = random_state();
    let ours = ccz4_rhs::rhs(&boxes, 0.0625, formulation, &params(formulation)).unwrap();
    let g = npy::read_f64(std::path::Path::new(&format!(
        "{DATA}grteclyn/rhs/{golden}"
    )))
    .unwrap();
    let errs = rel_errors(&ours, &g);
    let worst = errs
        .iter()
        .zip(CCZ4_VARS)
        .map(|(&(e, m), v)| format!("{v} {e:.1e} (max {m:.2e})"))
        .collect::<Vec<_>>()
        .join(", ");
    println!("{formulation:?}: {worst}");
    for ((e, _), v) in errs.iter().zip(CCZ4_VARS) {
        assert!(
            *e <= 1e-12,
            "{formulation:?} rhs of {v}: relative error {e:e} > 1e-12 ({worst})"
        );
    }
}

#[test]
fn ccz4_rhs_equals_grteclyn_pointwise() {
    check(Formulation::Ccz4, "random_state_rhs_ccz4.npy");
}

#[test]
fn bssn_rhs_equals_grteclyn_pointwise() {
    check(Formulation::Bssn, "random_state_rhs_bssn.npy");
}

// ---------------------------------------------------------------------------------------------
// Each parameter changed alone: the right-hand side changes where the equations say, and only
// there.

use gr_core::{D1Kind, D1Slot, Stencil, StencilOrder};
use ndarray::{s, Array3, Array4};

const DX: f64 = 0.0625;

/// The interior (3 ghost points) of variable `name` of every box: axes (box, x, y, z).
fn interior(boxes: &Boxes, name: &str) -> Array4<f64> {
    let v = boxes.var_index(name).unwrap();
    boxes.data.slice(s![.., v, 3..13, 3..13, 3..13]).to_owned()
}

/// The 1-D stencil `kind` along `axis` of variable `name`, on the interior of every box.
fn line(boxes: &Boxes, name: &str, kind: D1Kind, axis: usize) -> Array4<f64> {
    let v = boxes.var_index(name).unwrap();
    let slot = D1Slot {
        input: 0,
        axis,
        kind,
    };
    let st = Stencil::of_d1(StencilOrder::Fourth, &slot, DX).unwrap();
    let mut out = Array4::zeros((boxes.n_boxes(), 10, 10, 10));
    for b in 0..boxes.n_boxes() {
        let mut o = Array3::zeros((10, 10, 10));
        st.apply(boxes.data.slice(s![b, v, .., .., ..]), o.view_mut())
            .unwrap();
        out.slice_mut(s![b, .., .., ..]).assign(&o);
    }
    out
}

/// β^k ∂_k X with the stencil GRTeclyn chooses by the sign of β^k, computed here from the
/// stencils alone.
fn advection(boxes: &Boxes, name: &str) -> Array4<f64> {
    let mut out = Array4::zeros((boxes.n_boxes(), 10, 10, 10));
    for axis in 0..3 {
        let beta = interior(boxes, &format!("shift{}", axis + 1));
        let up = line(boxes, name, D1Kind::Upwind, axis);
        let down = line(boxes, name, D1Kind::Downwind, axis);
        ndarray::Zip::from(&mut out)
            .and(&beta)
            .and(&up)
            .and(&down)
            .for_each(|o, &b, &u, &d| *o += b * if b > 0.0 { u } else { d });
    }
    out
}

/// The Kreiss–Oliger operator summed over the axes, on the interior.
fn dissipation(boxes: &Boxes, name: &str) -> Array4<f64> {
    (0..3)
        .map(|axis| line(boxes, name, D1Kind::Dissipation, axis))
        .fold(Array4::zeros((boxes.n_boxes(), 10, 10, 10)), |a, b| a + b)
}

/// rhs(params with `name` = `value`) − rhs(params), axes (box, variable, x, y, z).
fn delta(boxes: &Boxes, f: Formulation, name: &str, value: f64) -> (Array5<f64>, f64) {
    let base = params(f);
    let changed: Vec<(&str, f64)> = base
        .iter()
        .map(|&(n, v)| (n, if n == name { value } else { v }))
        .collect();
    let r0 = ccz4_rhs::rhs(boxes, DX, f, &base).unwrap();
    let r1 = ccz4_rhs::rhs(boxes, DX, f, &changed).unwrap();
    let scale = r0.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    (r1 - r0, scale)
}

/// Checks `d` (the change of the rhs): variables in `expected` change by the given arrays (to
/// 1e-13 of the largest |rhs|), every other variable not at all (bit for bit).
fn check_delta(what: &str, d: &Array5<f64>, scale: f64, expected: &[(&str, Array4<f64>)]) {
    for (v, name) in CCZ4_VARS.iter().enumerate() {
        let dv = d.slice(s![.., v, .., .., ..]);
        match expected.iter().find(|(n, _)| n == name) {
            Some((_, e)) => {
                let err = (&dv - e).iter().fold(0.0f64, |m, x| m.max(x.abs()));
                let size = e.iter().fold(0.0f64, |m, x| m.max(x.abs()));
                assert!(size > 0.0, "{what}: the expected change of {name} is 0");
                assert!(
                    err <= 1e-13 * scale,
                    "{what}: change of the rhs of {name} off by {err:e} (change {size:e})"
                );
            }
            None => assert!(
                dv.iter().all(|&x| x == 0.0),
                "{what}: the rhs of {name} changed, but the equations say it does not"
            ),
        }
    }
}

/// The expected changes with borrowed names, as [`check_delta`] takes them.
fn named(v: &[(String, Array4<f64>)]) -> Vec<(&str, Array4<f64>)> {
    v.iter().map(|(n, a)| (n.as_str(), a.clone())).collect()
}

#[test]
fn each_gauge_parameter_changes_what_the_equations_say() {
    let boxes = random_state();
    let u = |n: &str| interior(&boxes, n);
    let (alpha, k, theta) = (u("lapse"), u("K"), u("Theta"));
    for f in [Formulation::Ccz4, Formulation::Bssn] {
        let check = |name: &str, value: f64, expected: &[(&str, Array4<f64>)]| {
            let (d, scale) = delta(&boxes, f, name, value);
            check_delta(&format!("{f:?} {name} = {value}"), &d, scale, expected);
        };
        // ∂_t α = lapse_advec_coeff β^k ∂_k α − lapse_coeff α^p (K − 2Θ), here p = 1, c = 2.
        let k2t = &k - &(&theta * 2.0);
        check("lapse_coeff", 3.0, &[("lapse", -(&alpha * &k2t))]);
        check(
            "lapse_power",
            2.0,
            &[("lapse", -2.0 * (&alpha * &alpha - &alpha) * &k2t)],
        );
        check(
            "lapse_advec_coeff",
            0.0,
            &[("lapse", -advection(&boxes, "lapse"))],
        );
        // ∂_t β^i = shift_advec_coeff β^k ∂_k β^i + shift_Gamma_coeff B^i.
        let shifts: Vec<(String, Array4<f64>)> = (1..=3)
            .map(|i| (format!("shift{i}"), 0.25 * u(&format!("B{i}"))))
            .collect();
        check("shift_Gamma_coeff", 1.0, &named(&shifts));
        // ∂_t B^i = shift_advec_coeff (β^k ∂_k B^i − β^k ∂_k Γ^i) + ∂_t Γ^i − η B^i.
        let advected: Vec<(String, Array4<f64>)> = (1..=3)
            .flat_map(|i| {
                let b =
                    advection(&boxes, &format!("B{i}")) - advection(&boxes, &format!("Gamma{i}"));
                [
                    (
                        format!("shift{i}"),
                        -advection(&boxes, &format!("shift{i}")),
                    ),
                    (format!("B{i}"), -b),
                ]
            })
            .collect();
        check("shift_advec_coeff", 0.0, &named(&advected));
        let bs: Vec<(String, Array4<f64>)> = (1..=3)
            .map(|i| (format!("B{i}"), -u(&format!("B{i}"))))
            .collect();
        check("eta", 2.0, &named(&bs));
        // Dissipation: σ Σ_axes KO(u) on every variable.
        let ko: Vec<(String, Array4<f64>)> = CCZ4_VARS
            .iter()
            .map(|n| (n.to_string(), -0.3 * dissipation(&boxes, n)))
            .collect();
        check("sigma", 0.0, &named(&ko));
        // Λ: ∂_t K −= 2αΛ·3/2 and ∂_tΘ −= αΛ in CCZ4; ∂_t K −= αΛ in BSSN.
        let lambda = 0.1;
        match f {
            Formulation::Ccz4 => check(
                "cosmological_constant",
                lambda,
                &[("K", -3.0 * lambda * &alpha), ("Theta", -lambda * &alpha)],
            ),
            Formulation::Bssn => {
                check("cosmological_constant", lambda, &[("K", -lambda * &alpha)]);
            }
        }
    }
}

#[test]
fn damping_parameters_act_in_ccz4_only() {
    let boxes = random_state();
    let (alpha, theta) = (interior(&boxes, "lapse"), interior(&boxes, "Theta"));
    // BSSN: Z = 0 and Θ frozen, so no κ has any effect.
    for (name, value) in [
        ("kappa1", 0.5),
        ("kappa2", 0.5),
        ("kappa3", 2.0),
        ("covariantZ4", 0.0),
    ] {
        let (d, scale) = delta(&boxes, Formulation::Bssn, name, value);
        check_delta(&format!("Bssn {name}"), &d, scale, &[]);
    }
    // CCZ4 with κ1 = 0.1, κ2 = 0, covariant Z4: ∂_t K ∋ −3 κ1 (1 + κ2) Θ, ∂_tΘ ∋ −½ κ1 Θ (4 +
    // 2 κ2); κ2 appears nowhere else.
    let (d, scale) = delta(&boxes, Formulation::Ccz4, "kappa2", 0.5);
    check_delta(
        "Ccz4 kappa2",
        &d,
        scale,
        &[("K", -0.15 * &theta), ("Theta", -0.05 * &theta)],
    );
    // κ1 also damps Z in ∂_t Γ^i ∋ −2 κ1 Z^i/χ, which B^i inherits; Z needs Γ̃^i of the
    // metric, so Γ and B are checked against each other.
    let gamma_b = |d: &Array5<f64>| -> Vec<(String, Array4<f64>)> {
        (0..3)
            .flat_map(|i| {
                let g = d.slice(s![.., 15 + i, .., .., ..]).to_owned();
                [
                    (format!("Gamma{}", i + 1), g.clone()),
                    (format!("B{}", i + 1), g),
                ]
            })
            .collect()
    };
    let (d1, scale) = delta(&boxes, Formulation::Ccz4, "kappa1", 0.2);
    let mut expected = gamma_b(&d1);
    expected.push(("K".into(), -0.3 * &theta));
    expected.push(("Theta".into(), -0.2 * &theta));
    check_delta("Ccz4 kappa1", &d1, scale, &named(&expected));
    // Without the covariant switch κ1 → κ1 α: every κ1 term is multiplied by α, so the change
    // is (α − 1) times that of raising κ1 by κ1 (0.1 → 0.2 above).
    let (d0, _) = delta(&boxes, Formulation::Ccz4, "covariantZ4", 0.0);
    let am1 = &alpha - 1.0;
    let expected: Vec<(String, Array4<f64>)> =
        ["K", "Theta", "Gamma1", "Gamma2", "Gamma3", "B1", "B2", "B3"]
            .iter()
            .map(|n| {
                let v = boxes.var_index(n).unwrap();
                (n.to_string(), &d1.slice(s![.., v, .., .., ..]) * &am1)
            })
            .collect();
    check_delta("Ccz4 covariantZ4", &d0, scale, &named(&expected));
    // κ3 enters ∂_t Γ^i (and so B^i) alone.
    let (d3, scale) = delta(&boxes, Formulation::Ccz4, "kappa3", 2.0);
    let expected = gamma_b(&d3);
    check_delta("Ccz4 kappa3", &d3, scale, &named(&expected));
}

/// One right-hand-side evaluation as a tape node: its value is the executor's forward, its
/// backward the executor's adjoint (the transposed one-sided and dissipation stencils
/// included).
#[test]
fn rhs_is_a_tape_node() {
    let boxes = random_state();
    for f in [Formulation::Ccz4, Formulation::Bssn] {
        let call = ccz4_rhs::rhs_kernel(f).call();
        let mut tape = gr_core::Tape::new();
        let x = tape.input_boxes(boxes.clone(), true).unwrap();
        let y = call.on_tape(&mut tape, x, DX).unwrap();
        let value = tape.value(y).unwrap().to_owned();
        assert_eq!(value, call.forward(&boxes, DX).unwrap().into_dyn());
        let w = value.mapv(|v| (3.0 * v).sin());
        let g = tape.backward_with(y, w.clone()).unwrap().remove(x).unwrap();
        let w5 = w.into_dimensionality::<ndarray::Ix5>().unwrap();
        let adjoint = call.adjoint(&boxes, DX, w5.view()).unwrap();
        assert_eq!(g, adjoint.into_dyn(), "{f:?}: tape backward vs the adjoint");
    }
}
