//! Activations and Sequential against central finite differences; Params (names, order,
//! flattening, gradients); PyTorch's Conv3d initialisation (bounds, variance, determinism).

mod common;

use common::{fd_check, random};
use gr_core::rng::SplitMix64;
use gr_core::tape::Tape;
use gr_nn::{
    activate, Activation, Conv3d, Gelu, Module, NnError, Padding, Params, Relu, Sequential,
};
use ndarray::{ArrayD, IxDyn};

/// Σ r·A(x) through the tape: the value and the gradient.
fn act_loss<A: Activation>(x: &ArrayD<f64>, r: &ArrayD<f64>) -> (f64, ArrayD<f64>) {
    let mut tape = Tape::new();
    let xv = tape.input(x.clone(), true).unwrap();
    let y = activate::<A>(&mut tape, xv).unwrap();
    let rv = tape.constant(r.clone()).unwrap();
    let yr = tape.mul(y, rv).unwrap();
    let l = tape.sum(yr).unwrap();
    let g = tape.backward(l).unwrap();
    (tape.scalar(l).unwrap(), g.get(xv).unwrap().clone())
}

#[test]
fn activations_match_finite_differences() {
    // Entries away from ReLU's kink, scaled to cover GELU's curved part.
    let x = random(&[3, 4, 50], 1).mapv(|v| if v.abs() < 1e-2 { v + 0.05 } else { 3.0 * v });
    let r = random(&[3, 4, 50], 2);
    let (_, g) = act_loss::<Relu>(&x, &r);
    let e = fd_check(|x| act_loss::<Relu>(x, &r).0, &x, &g, 1e-6);
    assert!(e < 1e-8, "relu: {e:e}");
    let (_, g) = act_loss::<Gelu>(&x, &r);
    let e = fd_check(|x| act_loss::<Gelu>(x, &r).0, &x, &g, 1e-5);
    assert!(e < 1e-8, "gelu: {e:e}");
}

#[test]
fn activation_values() {
    assert_eq!(Relu::value(-2.0), 0.0);
    assert_eq!(Relu::value(2.5), 2.5);
    assert_eq!(Relu::derivative(0.0), 0.0);
    assert_eq!(Gelu::value(0.0), 0.0);
    // Φ(1) = 0.841344746068542948585232545632... (Abramowitz & Stegun 26.2).
    assert!((Gelu::value(1.0) - 0.841_344_746_068_542_9).abs() < 2e-16);
    assert!((Gelu::value(-1.0) + (1.0 - 0.841_344_746_068_542_9)).abs() < 2e-16);
}

fn small_net() -> Sequential {
    Sequential::new()
        .push(Conv3d::new(2, 3, 3, Padding::Same, true).unwrap())
        .push(Gelu)
        .push(Conv3d::new(3, 3, 1, Padding::Same, false).unwrap())
        .push(Relu)
        .push(Conv3d::new(3, 2, 3, Padding::Valid, true).unwrap())
}

/// mean(net(x)²) with the parameters `p`, and its gradients (parameters flat, input).
fn net_loss(net: &Sequential, p: &Params, x: &ArrayD<f64>) -> (f64, Vec<f64>, ArrayD<f64>) {
    let mut tape = Tape::new();
    let vars = p.record(&mut tape).unwrap();
    let xv = tape.input(x.clone(), true).unwrap();
    let y = net.forward(&mut tape, xv, &vars).unwrap();
    let y2 = tape.square(y).unwrap();
    let l = tape.mean(y2).unwrap();
    let g = tape.backward(l).unwrap();
    (
        tape.scalar(l).unwrap(),
        p.flat_gradient(&vars, &g).unwrap(),
        g.get(xv).unwrap().clone(),
    )
}

#[test]
fn sequential_matches_finite_differences() {
    let net = small_net();
    let p = net.init_params(11);
    let x = random(&[2, 2, 5, 4, 6], 3);
    let (_, gp, gx) = net_loss(&net, &p, &x);
    let h = 1e-5;
    let e = fd_check(|x| net_loss(&net, &p, x).0, &x, &gx, h);
    assert!(e < 1e-7, "input: {e:e}");
    let flat = ArrayD::from_shape_vec(IxDyn(&[p.num_elements()]), p.to_flat()).unwrap();
    let gp = ArrayD::from_shape_vec(IxDyn(&[gp.len()]), gp).unwrap();
    let e = fd_check(
        |f| {
            let mut q = p.clone();
            q.set_flat(f.as_slice().unwrap()).unwrap();
            net_loss(&net, &q, &x).0
        },
        &flat,
        &gp,
        h,
    );
    assert!(e < 1e-7, "parameters: {e:e}");
}

#[test]
fn params_have_pytorch_names_order_and_flattening() {
    let net = small_net();
    let p = net.init_params(5);
    let names: Vec<_> = p.names().collect();
    assert_eq!(
        names,
        ["0.weight", "0.bias", "2.weight", "4.weight", "4.bias"]
    );
    assert_eq!(p.num_elements(), 3 * 2 * 27 + 3 + 3 * 3 + 2 * 3 * 27 + 2);
    p.check(&net.params()).unwrap();
    let flat = p.to_flat();
    assert_eq!(
        flat[..162],
        p.get("0.weight").unwrap().as_slice().unwrap()[..]
    );
    assert_eq!(
        flat[flat.len() - 2..],
        p.get("4.bias").unwrap().as_slice().unwrap()[..]
    );
    let mut q = p.clone();
    let doubled: Vec<f64> = flat.iter().map(|v| 2.0 * v).collect();
    q.set_flat(&doubled).unwrap();
    assert_eq!(
        q.get("2.weight").unwrap(),
        &(p.get("2.weight").unwrap() * 2.0)
    );
    assert!(matches!(q.set_flat(&flat[1..]), Err(NnError::Shape { .. })));

    let other = Sequential::new().push(Conv3d::new(2, 4, 3, Padding::Same, true).unwrap());
    let e = p.check(&other.params()).unwrap_err().to_string();
    assert!(
        e.contains("entry 0") && e.contains("[4, 2, 3, 3, 3]") && e.contains("[3, 2, 3, 3, 3]"),
        "{e}"
    );
    assert!(Params::new(vec![
        ("a".into(), random(&[1], 1)),
        ("a".into(), random(&[1], 2))
    ])
    .is_err());

    // Wrong input channels through the Sequential: a shape error, not a panic.
    let mut tape = Tape::new();
    let vars = p.record(&mut tape).unwrap();
    let x = tape.constant(random(&[1, 3, 4, 4, 4], 1)).unwrap();
    assert!(matches!(
        net.forward(&mut tape, x, &vars),
        Err(NnError::Shape { .. })
    ));
    assert!(net.forward(&mut tape, x, &vars[1..]).is_err());
}

#[test]
fn conv_init_is_pytorch_kaiming_uniform_and_deterministic() {
    let conv = Conv3d::new(16, 32, 3, Padding::Same, true).unwrap();
    let bound = 1.0 / (16.0f64 * 27.0).sqrt();
    let (w, b) = conv.init(&mut SplitMix64(42));
    let b = b.unwrap();
    assert_eq!(w.shape(), [32, 16, 3, 3, 3]);
    assert!(w.iter().chain(b.iter()).all(|v| v.abs() <= bound));
    // U(-b, b) has variance b²/3; with n = 13824 draws the sample variance has a relative
    // standard deviation of sqrt(0.8/n) ≈ 0.76%, so 4% is > 5 sigma. The mean is within 5
    // standard errors of 0; the extremes come close to ±b.
    let n = w.len() as f64;
    let mean = w.sum() / n;
    let var = w.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / (n - 1.0);
    assert!(
        (var / (bound * bound / 3.0) - 1.0).abs() < 0.04,
        "variance {var} vs {}",
        bound * bound / 3.0
    );
    assert!(mean.abs() < 5.0 * bound / (3.0 * n).sqrt(), "mean {mean}");
    assert!(w.iter().any(|v| *v > 0.99 * bound) && w.iter().any(|v| *v < -0.99 * bound));
    assert_eq!(conv.init(&mut SplitMix64(42)), (w.clone(), Some(b)));
    assert_ne!(conv.init(&mut SplitMix64(43)).0, w);
    let net = Sequential::new().push(conv.clone()).push(Relu).push(conv);
    assert_eq!(net.init_params(1), net.init_params(1));
    assert_ne!(
        net.init_params(1).get("0.weight"),
        net.init_params(1).get("2.weight")
    );
}
