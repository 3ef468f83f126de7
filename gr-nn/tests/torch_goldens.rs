//! Against PyTorch float64 (fixtures/make_torch_goldens.py): Conv3d values and gradients,
//! GELU, a 3-layer Sequential's loss and gradients, and Adam and L-BFGS trajectories.

mod common;

use std::path::Path;

use common::rel_err;
use gr_core::tape::Tape;
use gr_nn::safetensors::{load, SafeTensors};
use gr_nn::{
    activate, Adam, AdamConfig, Conv3d, Gelu, Lbfgs, LbfgsConfig, LineSearch, Module, Padding,
    Params, Sequential,
};
use ndarray::ArrayD;

/// Agreement asked of f64 results, relative to the largest golden magnitude.
const TOL: f64 = 1e-12;

fn goldens() -> SafeTensors {
    load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/torch_goldens.safetensors"))
        .unwrap()
}

fn get<'a>(g: &'a SafeTensors, name: &str) -> &'a ArrayD<f64> {
    g.get(name)
        .unwrap_or_else(|| panic!("golden '{name}' missing"))
}

fn assert_close(got: &ArrayD<f64>, want: &ArrayD<f64>, what: &str) {
    let e = rel_err(got, want);
    assert!(e < TOL, "{what}: relative error {e:e}");
}

#[test]
fn conv3d_values_and_gradients_match_pytorch() {
    let g = goldens();
    for (tag, pad) in [("same", Padding::Same), ("valid", Padding::Valid)] {
        let conv = Conv3d::new(3, 4, 3, pad, true).unwrap();
        let mut tape = Tape::new();
        let x = tape.input(get(&g, "conv.x").clone(), true).unwrap();
        let w = tape.input(get(&g, "conv.weight").clone(), true).unwrap();
        let b = tape.input(get(&g, "conv.bias").clone(), true).unwrap();
        let y = conv.apply(&mut tape, x, w, Some(b)).unwrap();
        assert_close(
            &tape.value(y).unwrap().to_owned(),
            get(&g, &format!("conv.{tag}.y")),
            tag,
        );
        let grads = tape
            .backward_with(y, get(&g, &format!("conv.{tag}.r")).clone())
            .unwrap();
        for (v, name) in [(x, "grad_x"), (w, "grad_weight"), (b, "grad_bias")] {
            assert_close(
                grads.get(v).unwrap(),
                get(&g, &format!("conv.{tag}.{name}")),
                name,
            );
        }
    }
}

#[test]
fn gelu_values_and_derivatives_match_pytorch_and_50_digit_values() {
    let g = goldens();
    let mut tape = Tape::new();
    let x = tape.input(get(&g, "gelu.x").clone(), true).unwrap();
    let y = activate::<Gelu>(&mut tape, x).unwrap();
    let s = tape.sum(y).unwrap();
    let grads = tape.backward(s).unwrap();
    let (yv, gv) = (tape.value(y).unwrap().to_owned(), grads.get(x).unwrap());
    assert_close(&yv, get(&g, "gelu.y"), "gelu vs torch");
    assert_close(gv, get(&g, "gelu.grad"), "gelu' vs torch");
    // Elementwise against 50-digit values: a few ulp times the condition number (1 + x²) of
    // Φ at x, relative to the value (to the size of the terms Φ and xφ for the derivative).
    let xs = get(&g, "gelu.x");
    let (ye, ge, gs) = (
        get(&g, "gelu.exact"),
        get(&g, "gelu.exact_grad"),
        get(&g, "gelu.grad_scale"),
    );
    for i in 0..xs.len() {
        let tol = 4.0 * f64::EPSILON * (1.0 + xs[i] * xs[i]);
        let (a, b) = (yv[i], ye[i]);
        assert!(
            (a - b).abs() <= tol * b.abs(),
            "gelu({:e}): {a:e} vs {b:e}",
            xs[i]
        );
        let (a, b) = (gv[i], ge[i]);
        assert!(
            (a - b).abs() <= tol * gs[i],
            "gelu'({:e}): {a:e} vs {b:e}",
            xs[i]
        );
    }
}

fn net() -> Sequential {
    Sequential::new()
        .push(Conv3d::new(2, 4, 3, Padding::Same, true).unwrap())
        .push(Gelu)
        .push(Conv3d::new(4, 2, 3, Padding::Same, true).unwrap())
}

fn initial_params(g: &SafeTensors) -> Params {
    let names = ["0.weight", "0.bias", "2.weight", "2.bias"];
    let p = Params::new(
        names
            .iter()
            .map(|n| (n.to_string(), get(g, &format!("seq.param.{n}")).clone()))
            .collect(),
    )
    .unwrap();
    p.check(&net().params()).unwrap();
    p
}

/// mean(net(x)²) and its flat gradient at the parameters `flat`.
fn loss_and_grad(
    net: &Sequential,
    params: &mut Params,
    x: &ArrayD<f64>,
    flat: &[f64],
) -> (f64, Vec<f64>) {
    params.set_flat(flat).unwrap();
    let mut tape = Tape::new();
    let vars = params.record(&mut tape).unwrap();
    let xv = tape.constant(x.clone()).unwrap();
    let y = net.forward(&mut tape, xv, &vars).unwrap();
    let y2 = tape.square(y).unwrap();
    let loss = tape.mean(y2).unwrap();
    let grads = tape.backward(loss).unwrap();
    (
        tape.scalar(loss).unwrap(),
        params.flat_gradient(&vars, &grads).unwrap(),
    )
}

/// The golden parameters `{tag}.step{step}.*`, flat.
fn golden_flat(g: &SafeTensors, tag: &str, step: usize) -> ArrayD<f64> {
    let v: Vec<f64> = ["0.weight", "0.bias", "2.weight", "2.bias"]
        .iter()
        .flat_map(|n| {
            get(g, &format!("{tag}.step{step}.{n}"))
                .iter()
                .copied()
                .collect::<Vec<_>>()
        })
        .collect();
    ArrayD::from_shape_vec(vec![v.len()], v).unwrap()
}

fn as_array(v: &[f64]) -> ArrayD<f64> {
    ArrayD::from_shape_vec(vec![v.len()], v.to_vec()).unwrap()
}

#[test]
fn sequential_loss_and_gradients_match_pytorch() {
    let g = goldens();
    let (net, params) = (net(), initial_params(&g));
    let x = get(&g, "seq.x");
    let mut tape = Tape::new();
    let vars = params.record(&mut tape).unwrap();
    let xv = tape.input(x.clone(), true).unwrap();
    let y = net.forward(&mut tape, xv, &vars).unwrap();
    let y2 = tape.square(y).unwrap();
    let loss = tape.mean(y2).unwrap();
    let grads = tape.backward(loss).unwrap();
    let want = get(&g, "seq.loss")[0];
    assert!((tape.scalar(loss).unwrap() - want).abs() < TOL * want.abs());
    for (name, v) in params.names().zip(&vars) {
        assert_close(
            grads.get(*v).unwrap(),
            get(&g, &format!("seq.grad.{name}")),
            name,
        );
    }
    assert_close(grads.get(xv).unwrap(), get(&g, "seq.grad_x"), "grad x");
}

#[test]
fn adam_trajectory_matches_pytorch() {
    let g = goldens();
    let configs = [
        (
            "adam",
            AdamConfig {
                lr: 1e-2,
                ..AdamConfig::default()
            },
        ),
        (
            "adam_wd",
            AdamConfig {
                lr: 1e-2,
                weight_decay: 0.1,
                betas: (0.8, 0.99),
                ..AdamConfig::default()
            },
        ),
    ];
    for (tag, config) in configs {
        let (net, mut params) = (net(), initial_params(&g));
        let x = get(&g, "seq.x").clone();
        let mut flat = params.to_flat();
        let mut adam = Adam::new(config, flat.len()).unwrap();
        for step in 0..3 {
            let (_, grad) = loss_and_grad(&net, &mut params, &x, &flat);
            adam.step(&mut flat, &grad).unwrap();
            assert_close(
                &as_array(&flat),
                &golden_flat(&g, tag, step),
                &format!("{tag} step {step}"),
            );
        }
    }
}

#[test]
fn lbfgs_trajectory_matches_pytorch() {
    let g = goldens();
    let configs = [
        ("lbfgs", 0.5, LineSearch::None),
        ("lbfgs_wolfe", 1.0, LineSearch::StrongWolfe),
    ];
    for (tag, lr, line_search) in configs {
        let (net, mut params) = (net(), initial_params(&g));
        let x = get(&g, "seq.x").clone();
        let mut flat = params.to_flat();
        let config = LbfgsConfig {
            lr,
            max_iter: 5,
            history_size: 3,
            line_search,
            ..LbfgsConfig::default()
        };
        let mut opt = Lbfgs::new(config, flat.len()).unwrap();
        for step in 0..2 {
            let loss = opt
                .step(&mut flat, |p| Ok(loss_and_grad(&net, &mut params, &x, p)))
                .unwrap();
            let want = get(&g, &format!("{tag}.step{step}.loss"))[0];
            assert!(
                (loss - want).abs() < TOL * want.abs(),
                "{tag} step {step} loss {loss} vs {want}"
            );
            assert_close(
                &as_array(&flat),
                &golden_flat(&g, tag, step),
                &format!("{tag} step {step}"),
            );
        }
        assert_eq!(
            opt.func_evals() as f64,
            get(&g, &format!("{tag}.func_evals"))[0],
            "{tag} evaluations"
        );
    }
}
