//! Adam and L-BFGS on an ill-conditioned convex quadratic with a known minimum; optimiser
//! state round trips through safetensors and resumes the same trajectory.

use std::collections::BTreeMap;
use std::path::Path;

use gr_core::rng::SplitMix64;
use gr_nn::safetensors::{from_bytes, to_bytes};
use gr_nn::{Adam, AdamConfig, Lbfgs, LbfgsConfig, LineSearch, NnError, StateTensors};

/// f(x) = ½ Σ_ij (x-x*)_i A_ij (x-x*)_j with A = Qᵀ diag(λ … 1000λ) Q (Q a product of
/// Givens rotations), condition number 1000; minimum 0 at x* = (1, -2, 3, ...).
struct Quadratic {
    a: Vec<Vec<f64>>,
    xstar: Vec<f64>,
}

impl Quadratic {
    fn new(n: usize, lambda: f64) -> Self {
        let mut a = vec![vec![0.0; n]; n];
        for (i, row) in a.iter_mut().enumerate() {
            row[i] = lambda * 10f64.powf(3.0 * i as f64 / (n - 1) as f64);
        }
        let mut r = SplitMix64(9);
        for _ in 0..3 * n {
            let (i, j) = (r.below(n), r.below(n));
            if i == j {
                continue;
            }
            let th = r.uniform(0.0, std::f64::consts::PI);
            let (c, s) = (th.cos(), th.sin());
            // A ← G A Gᵀ for the rotation G in the (i, j) plane.
            for row in a.iter_mut() {
                let (ai, aj) = (row[i], row[j]);
                row[i] = c * ai - s * aj;
                row[j] = s * ai + c * aj;
            }
            let (mut ri, mut rj) = (std::mem::take(&mut a[i]), std::mem::take(&mut a[j]));
            for (x, y) in ri.iter_mut().zip(rj.iter_mut()) {
                (*x, *y) = (c * *x - s * *y, s * *x + c * *y);
            }
            (a[i], a[j]) = (ri, rj);
        }
        let xstar = (0..n)
            .map(|i| (i as f64 + 1.0) * if i % 2 == 0 { 1.0 } else { -1.0 })
            .collect();
        Quadratic { a, xstar }
    }

    fn eval(&self, x: &[f64]) -> (f64, Vec<f64>) {
        let d: Vec<f64> = x.iter().zip(&self.xstar).map(|(x, s)| x - s).collect();
        let g: Vec<f64> = self
            .a
            .iter()
            .map(|row| row.iter().zip(&d).map(|(a, d)| a * d).sum())
            .collect();
        (0.5 * d.iter().zip(&g).map(|(d, g)| d * g).sum::<f64>(), g)
    }

    fn dist(&self, x: &[f64]) -> f64 {
        x.iter()
            .zip(&self.xstar)
            .map(|(x, s)| (x - s).abs())
            .fold(0.0, f64::max)
    }
}

#[test]
fn adam_converges_to_the_minimum() {
    let q = Quadratic::new(12, 1.0);
    let mut x = vec![0.0; 12];
    let mut adam = Adam::new(
        AdamConfig {
            lr: 0.05,
            ..AdamConfig::default()
        },
        12,
    )
    .unwrap();
    for step in 0..20000 {
        let (_, g) = q.eval(&x);
        // A decaying rate lets Adam settle (its steps are ~lr regardless of the gradient).
        adam.set_lr(0.05 / (1.0 + step as f64 / 500.0)).unwrap();
        adam.step(&mut x, &g).unwrap();
    }
    assert!(
        q.dist(&x) < 1e-6,
        "Adam ended {} from the minimum",
        q.dist(&x)
    );
    assert_eq!(adam.steps(), 20000);
}

#[test]
fn lbfgs_converges_to_the_minimum() {
    // PyTorch keeps a curvature pair only if yᵀs > 1e-10 (absolute); with λ = 1e6 pairs are
    // kept down to steps of ~1e-8, so the iteration can get that close.
    let q = Quadratic::new(12, 1e6);
    for (ls, steps) in [(LineSearch::None, 200), (LineSearch::StrongWolfe, 10)] {
        let mut x = vec![0.0; 12];
        let config = LbfgsConfig {
            line_search: ls,
            history_size: 10,
            tolerance_grad: 1e-12,
            tolerance_change: 0.0,
            lr: if ls == LineSearch::None { 0.5 } else { 1.0 },
            ..LbfgsConfig::default()
        };
        let mut opt = Lbfgs::new(config, 12).unwrap();
        for _ in 0..steps {
            opt.step(&mut x, |p| Ok(q.eval(p))).unwrap();
        }
        assert!(
            q.dist(&x) < 1e-8,
            "{ls:?}: ended {} from the minimum",
            q.dist(&x)
        );
    }
}

fn through_file(state: &StateTensors) -> StateTensors {
    let views: Vec<_> = state.iter().map(|(n, a)| (n.as_str(), a.view())).collect();
    from_bytes(
        &to_bytes(&views, &BTreeMap::new()).unwrap(),
        Path::new("state"),
    )
    .unwrap()
    .tensors
}

#[test]
fn optimiser_state_round_trips_and_resumes_the_same_trajectory() {
    let q = Quadratic::new(6, 1.0);
    let config = LbfgsConfig {
        max_iter: 3,
        history_size: 4,
        line_search: LineSearch::StrongWolfe,
        ..LbfgsConfig::default()
    };
    let (mut a, mut xa) = (Lbfgs::new(config, 6).unwrap(), vec![0.0; 6]);
    a.step(&mut xa, |p| Ok(q.eval(p))).unwrap();
    a.step(&mut xa, |p| Ok(q.eval(p))).unwrap();
    let mut b = Lbfgs::new(config, 6).unwrap();
    b.set_state(&through_file(&a.state())).unwrap();
    assert_eq!(a, b);
    let mut xb = xa.clone();
    a.step(&mut xa, |p| Ok(q.eval(p))).unwrap();
    b.step(&mut xb, |p| Ok(q.eval(p))).unwrap();
    assert_eq!(xa, xb);

    let mut adam = Adam::new(AdamConfig::default(), 6).unwrap();
    let mut x = vec![0.0; 6];
    let g = q.eval(&x).1;
    adam.step(&mut x, &g).unwrap();
    let mut other = Adam::new(AdamConfig::default(), 6).unwrap();
    other.set_state(&through_file(&adam.state())).unwrap();
    assert_eq!(adam, other);
    let mut short = Adam::new(AdamConfig::default(), 5).unwrap();
    assert!(short.set_state(&adam.state()).is_err());
}

#[test]
fn bad_configurations_and_lengths_are_errors() {
    assert!(Adam::new(
        AdamConfig {
            lr: -1.0,
            ..AdamConfig::default()
        },
        3
    )
    .is_err());
    assert!(Adam::new(
        AdamConfig {
            betas: (0.9, 1.0),
            ..AdamConfig::default()
        },
        3
    )
    .is_err());
    assert!(Lbfgs::new(
        LbfgsConfig {
            history_size: 0,
            ..LbfgsConfig::default()
        },
        3
    )
    .is_err());
    let mut adam = Adam::new(AdamConfig::default(), 3).unwrap();
    assert!(matches!(
        adam.step(&mut [0.0; 3], &[1.0; 2]),
        Err(NnError::Shape { .. })
    ));
    let mut opt = Lbfgs::new(LbfgsConfig::default(), 3).unwrap();
    let e = opt
        .step(&mut [1.0; 3], |_| Ok((1.0, vec![1.0; 2])))
        .unwrap_err();
    assert!(e.to_string().contains("L-BFGS gradient"), "{e}");
}
