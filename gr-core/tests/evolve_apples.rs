//! The standard tests of numerical-relativity codes ("apples with apples", Alcubierre et al.,
//! gr-qc/0305023) on GRTeclyn's equations as `gr` evolves them: the gauge wave and the linear
//! wave converge at 4th order to their exact solutions, and noise on Minkowski space does not
//! grow (robust stability).

use gr_core::ccz4_rhs::{rhs_kernel, Formulation};
use gr_core::evolve::{Boundaries, Evolution, Fixes, Setup, UniformGrid};
use gr_core::initial_data::{Gauge, GaugeWave, LinearWave, MetricInitialData, Spacetime};
use gr_core::rng::SplitMix64;
use gr_core::Call;

/// A periodic grid of `n × 4 × 4` cells over one wavelength (d = 1) along x, boxes of 4³.
fn setup(n: usize, rhs: Call) -> Setup {
    let dx = 1.0 / n as f64;
    Setup {
        grid: UniformGrid::new([n, 4, 4], dx, [-0.5, 0.0, 0.0], 4).unwrap(),
        boundaries: Boundaries::periodic(),
        fixes: Fixes::default(),
        rhs,
        dt_multiplier: 0.25,
    }
}

fn call(params: &[(&str, f64)]) -> Call {
    let mut c = rhs_kernel(Formulation::Ccz4).call();
    for &(name, value) in params {
        c = c.param(name, value).unwrap();
    }
    c
}

/// Harmonic slicing with zero shift, no damping (the gauge of the exact gauge wave).
fn harmonic() -> Call {
    call(&[
        ("lapse_coeff", 1.0),
        ("lapse_power", 2.0),
        ("lapse_advec_coeff", 0.0),
        ("shift_Gamma_coeff", 0.0),
        ("kappa1", 0.0),
        ("sigma", 0.1),
    ])
}

/// How an error is measured: the max difference over the grid, or the difference of the
/// amplitudes of the fundamental mode `sin(2π x)`, `cos(2π x)` (where the exact solution is
/// one of the linearised equations: the nonlinear terms go into other modes, to leading order).
#[derive(Clone, Copy)]
enum Measure {
    Max,
    Fundamental,
}

/// The error of each of `vars` after evolving `at(0)` to `t = 1` on `n` cells, against
/// `at(1)`.
fn errors<S: Spacetime + Sync>(
    n: usize,
    rhs: &Call,
    vars: &[&str],
    measure: Measure,
    at: impl Fn(f64) -> S,
) -> Vec<f64> {
    let data = |t| MetricInitialData::new(at(t), Gauge::Metric);
    let mut e = Evolution::from_initial_data(setup(n, rhs.clone()), &data(0.0)).unwrap();
    for _ in 0..4 * n {
        e.step().unwrap();
    }
    assert!((e.time() - 1.0).abs() < 1e-12);
    let exact = Evolution::from_initial_data(setup(n, rhs.clone()), &data(1.0)).unwrap();
    let (a, b) = (e.to_hierarchy().unwrap(), exact.to_hierarchy().unwrap());
    let grid = e.setup().grid;
    vars.iter()
        .map(|v| {
            let i = a.var_index(v).unwrap();
            let (mut max, mut modes) = (0.0f64, [0.0f64; 2]);
            for (p, q) in a.levels[0].patches.iter().zip(&b.levels[0].patches) {
                for ((c, &x), &y) in p
                    .data
                    .index_axis(ndarray::Axis(0), i)
                    .indexed_iter()
                    .zip(q.data.index_axis(ndarray::Axis(0), i).iter())
                {
                    max = max.max((x - y).abs());
                    let pos = grid.position([c.0 as i64 + p.bx.lo[0], 0, 0])[0];
                    let k = 2.0 * std::f64::consts::PI * pos;
                    modes[0] += (x - y) * k.sin();
                    modes[1] += (x - y) * k.cos();
                }
            }
            match measure {
                Measure::Max => max,
                Measure::Fundamental => 2.0 * modes[0].hypot(modes[1]) / grid.n_cells() as f64,
            }
        })
        .collect()
}

/// Errors at 32, 64 and 128 cells per wavelength fall by 2⁴ per doubling.
fn assert_fourth_order<S: Spacetime + Sync>(
    rhs: Call,
    vars: &[&str],
    measure: Measure,
    at: impl Fn(f64) -> S + Copy,
) {
    let e: Vec<Vec<f64>> = [32, 64, 128]
        .iter()
        .map(|&n| errors(n, &rhs, vars, measure, at))
        .collect();
    for (k, v) in vars.iter().enumerate() {
        let orders = [(e[0][k] / e[1][k]).log2(), (e[1][k] / e[2][k]).log2()];
        println!(
            "{v:>6}: error {:.3e} {:.3e} {:.3e}, orders {:.2} {:.2}",
            e[0][k], e[1][k], e[2][k], orders[0], orders[1]
        );
        assert!(
            (3.7..4.5).contains(&orders[1]),
            "{v}: order {:.2} between 64 and 128 cells (errors {:?})",
            orders[1],
            [e[0][k], e[1][k], e[2][k]]
        );
    }
}

#[test]
fn gauge_wave_converges_at_fourth_order() {
    assert_fourth_order(
        harmonic(),
        &["chi", "h11", "K", "A11", "lapse", "Gamma1"],
        Measure::Max,
        |t0| GaugeWave {
            amplitude: 0.01,
            wavelength: 1.0,
            t0,
        },
    );
}

#[test]
fn linear_wave_converges_at_fourth_order() {
    // The moving-puncture gauge (1+log, Gamma driver) that the binaries use: K = 0 and the
    // shift stays 0 to O(A²). A = 1e-5, measured on the fundamental mode: with the test's
    // 1e-8 the truncation errors are at rounding level beyond 32 cells, and at 1e-4 the O(A³)
    // terms the linearised solution leaves out (19 A³ in that mode) show at 128 cells.
    assert_fourth_order(
        call(&[("sigma", 0.1)]),
        &["h22", "h33", "A22", "A33"],
        Measure::Fundamental,
        |t0| LinearWave {
            amplitude: 1e-5,
            wavelength: 1.0,
            t0,
        },
    );
}

/// How far a noisy Minkowski evolution is from flat space at one time: the largest
/// deviation of any variable, and the mean deviation (the zero mode) of α and of Θ.
#[derive(Clone, Copy, Debug)]
struct Deviation {
    max: f64,
    mean_lapse: f64,
    mean_theta: f64,
}

/// Minkowski space with noise of amplitude `eps` on every variable, evolved on `n × 4 × 4`
/// cells: its [`Deviation`] at each of `times` (crossing times).
fn noisy_minkowski(n: usize, eps: f64, times: &[f64], rhs: Call) -> Vec<Deviation> {
    let flat = MetricInitialData::new(
        GaugeWave {
            amplitude: 0.0,
            wavelength: 1.0,
            t0: 0.0,
        },
        Gauge::Metric,
    );
    let flat_state = Evolution::from_initial_data(setup(n, rhs.clone()), &flat).unwrap();
    let mut state = flat_state.state().clone();
    let mut rng = SplitMix64(7);
    state
        .data
        .iter_mut()
        .for_each(|x| *x += rng.uniform(-eps, eps));
    let mut e = Evolution::new(setup(n, rhs), state, 0.0, 0).unwrap();
    let flat = flat_state.to_hierarchy().unwrap();
    let mut out = Vec::new();
    for &t in times {
        while e.time() < t - 0.5 * e.dt() {
            e.step().unwrap();
        }
        let a = e.to_hierarchy().unwrap();
        let pairs = || a.levels[0].patches.iter().zip(&flat.levels[0].patches);
        let mean = |var: &str| {
            let v = a.var_index(var).unwrap();
            let (sum, count) = pairs().fold((0.0, 0), |(s, c), (p, q)| {
                let (p, q) = (
                    p.data.index_axis(ndarray::Axis(0), v),
                    q.data.index_axis(ndarray::Axis(0), v),
                );
                let d: f64 = p.iter().zip(q.iter()).map(|(x, y)| x - y).sum();
                (s + d, c + p.len())
            });
            sum / count as f64
        };
        let max = pairs()
            .flat_map(|(p, q)| {
                p.data
                    .iter()
                    .zip(q.data.iter())
                    .map(|(x, y)| (x - y).abs())
                    .collect::<Vec<_>>()
            })
            .fold(0.0, f64::max);
        out.push(Deviation {
            max,
            mean_lapse: mean("lapse"),
            mean_theta: mean("Theta"),
        });
    }
    out
}

#[test]
fn noise_on_minkowski_grows_at_most_linearly() {
    // Apples with apples: noise of 1e-10 on 50 cells per wavelength (ρ = 1; 48 here, boxes
    // of 4³), for 20 crossing times (docs/evolution.md reports the 1000 of the test). The
    // noise's mean in K drives the 1+log lapse linearly in time; what must not happen is
    // faster growth: doubling the time at most doubles the deviation, up to a margin. The
    // zero mode of Θ is damped (κ1): it must decay, not be held by the rounding of the
    // second derivatives of fields near 1 (which once made the lapse's mean grow as t²).
    let times = [0.0, 5.0, 10.0, 20.0];
    let d = noisy_minkowski(48, 1e-10, &times, call(&[]));
    println!("deviation from flat space at t = {times:?}: {d:?}");
    assert!(d[3].max < 1e-7, "the deviation reached {:e}", d[3].max);
    assert!(
        d[3].max / d[2].max < 2.5,
        "from t = 10 to 20 the deviation grew {:.2}x: {d:?}",
        d[3].max / d[2].max
    );
    assert!(
        d[3].mean_lapse / d[2].mean_lapse < 2.5,
        "from t = 10 to 20 the lapse's mean grew {:.2}x: {d:?}",
        d[3].mean_lapse / d[2].mean_lapse
    );
    assert!(
        d[3].mean_theta.abs() < 0.2 * d[0].mean_theta.abs(),
        "the mean of Θ did not decay: {d:?}"
    );
}

#[test]
#[ignore = "about 30 min on one core (docs/evolution.md reports the run)"]
fn noise_on_minkowski_for_1000_crossing_times() {
    let times = [0.0, 10.0, 100.0, 250.0, 500.0, 1000.0];
    let d = noisy_minkowski(48, 1e-10, &times, call(&[]));
    println!("deviation from flat space at t = {times:?}: {d:?}");
    // Linear growth at most: from t = 100 to 1000 a factor 10, with margin.
    assert!(d[5].max / d[2].max < 15.0, "{d:?}");
}
