//! Reverse mode through RK4 steps with every boundary condition: the gradient of a function
//! of the evolved state with respect to the initial state, against central differences at
//! single entries and along a random direction (Richardson-extrapolated), for one step (the
//! dot test of a step with its boundaries) and several; checkpointing does not change it.

use gr_core::ccz4_rhs::{rhs_kernel, Formulation};
use gr_core::evolve::{Boundaries, Boundary, Evolution, Fixes, Setup, UniformGrid};
use gr_core::rng::SplitMix64;
use gr_core::{Boxes, CCZ4_VARS};

/// 12³ cells in boxes of 6³: Sommerfeld on both x faces and high y, reflective low y,
/// periodic z.
fn setup() -> Setup {
    let s = Boundary::Sommerfeld;
    let mut rhs = rhs_kernel(Formulation::Ccz4).call();
    for (name, value) in [("shift_advec_coeff", 1.0), ("sigma", 0.3)] {
        rhs = rhs.param(name, value).unwrap();
    }
    Setup {
        grid: UniformGrid::new([12, 12, 12], 0.1, [0.0; 3], 6).unwrap(),
        boundaries: Boundaries {
            lo: [s, Boundary::Reflective, Boundary::Periodic],
            hi: [s, s, Boundary::Periodic],
            center: [0.6, 0.0, 0.6],
            asymptotic: Boundaries::flat_space_asymptotics(),
        },
        fixes: Fixes::default(),
        rhs,
        dt_multiplier: 0.25,
    }
}

/// Flat space with a shift that stays away from 0 (the upwind stencils switch there) and
/// noise of 1e-3 on every variable, at every point (ghosts are refilled anyway).
fn state(seed: u64) -> Boxes {
    let grid = setup().grid;
    let n = grid.box_cells + 6;
    let mut b = Boxes::zeros_ccz4(grid.n_boxes(), n);
    let mut rng = SplitMix64(seed);
    for (v, name) in CCZ4_VARS.iter().enumerate() {
        let base = match *name {
            "chi" | "h11" | "h22" | "h33" | "lapse" => 1.0,
            "shift1" => 0.1,
            "shift2" => 0.08,
            "shift3" => -0.06,
            _ => 0.0,
        };
        b.data
            .index_axis_mut(ndarray::Axis(1), v)
            .iter_mut()
            .for_each(|x| *x = base + rng.uniform(-1e-3, 1e-3));
    }
    b
}

/// The weights λ of the objective J = Σ λ · u over the valid cells (0 on the ghosts).
fn weights() -> Boxes {
    let mut w = state(11);
    let mut rng = SplitMix64(5);
    let g = 3;
    w.data.indexed_iter_mut().for_each(|((_, _, i, j, k), x)| {
        let valid = [i, j, k].iter().all(|&p| p >= g && p < g + 6);
        *x = if valid { rng.uniform(-1.0, 1.0) } else { 0.0 };
    });
    w
}

fn objective(e: &Evolution, w: &Boxes) -> f64 {
    e.state()
        .data
        .iter()
        .zip(w.data.iter())
        .map(|(u, l)| u * l)
        .sum()
}

/// J after `steps` steps from `u0`.
fn j_after(u0: &Boxes, steps: usize, w: &Boxes) -> f64 {
    let mut e = Evolution::new(setup(), u0.clone(), 0.0, 0).unwrap();
    for _ in 0..steps {
        e.step().unwrap();
    }
    objective(&e, w)
}

fn gradient(u0: &Boxes, steps: usize, every: Option<usize>, w: &Boxes) -> (f64, Boxes) {
    let mut e = Evolution::new(setup(), u0.clone(), 0.0, 0).unwrap();
    e.gradient(steps, every, |e| Ok((objective(e, w), w.clone())))
        .unwrap()
}

#[test]
fn gradient_matches_differences_at_entries() {
    let (u0, w) = (state(1), weights());
    let steps = 3;
    let (j, grad) = gradient(&u0, steps, None, &w);
    assert!((j - j_after(&u0, steps, &w)).abs() <= 1e-12 * j.abs().max(1.0));
    let max = grad.data.iter().fold(0.0f64, |m, g| m.max(g.abs()));
    let mut rng = SplitMix64(9);
    let g = 3;
    // Random valid entries, and entries in the Sommerfeld layers, at the reflective face and
    // at the periodic seam.
    let mut entries: Vec<[usize; 5]> = (0..12)
        .map(|_| {
            [
                rng.below(8),
                rng.below(25),
                g + rng.below(6),
                g + rng.below(6),
                g + rng.below(6),
            ]
        })
        .collect();
    entries.extend([
        [0, 0, g, g + 2, g + 3],
        [1, 19, g + 1, g, g + 5],
        [7, 7, g + 5, g + 5, g],
        [3, 13, g + 5, g + 4, g + 5],
    ]);
    for e in entries {
        let h = 1e-6;
        let at = |d: f64| {
            let mut u = u0.clone();
            u.data[e] += d;
            j_after(&u, steps, &w)
        };
        let fd = (at(h) - at(-h)) / (2.0 * h);
        let ad = grad.data[e];
        println!(
            "entry {e:?} ({}): adjoint {ad:.12e}, differences {fd:.12e}",
            CCZ4_VARS[e[1]]
        );
        assert!(
            (ad - fd).abs() <= 1e-6 * max,
            "entry {e:?}: adjoint {ad:e} vs differences {fd:e} (max |grad| {max:e})"
        );
    }
    // Ghost entries of the initial state do not matter (they are refilled).
    assert!(grad.data.indexed_iter().all(|((_, _, i, j, k), x)| {
        [i, j, k].iter().all(|&p| p >= g && p < g + 6) || *x == 0.0
    }));
}

#[test]
fn directional_derivative_matches_extrapolated_differences() {
    let (u0, w) = (state(2), weights());
    let mut rng = SplitMix64(17);
    let mut dir = u0.clone();
    dir.data
        .iter_mut()
        .for_each(|x| *x = rng.uniform(-1.0, 1.0));
    for steps in [1, 4] {
        let (_, grad) = gradient(&u0, steps, None, &w);
        let ad: f64 = grad
            .data
            .iter()
            .zip(dir.data.iter())
            .map(|(g, d)| g * d)
            .sum();
        let d = |h: f64| {
            let shifted = |s: f64| {
                let mut u = u0.clone();
                u.data.zip_mut_with(&dir.data, |x, d| *x += s * d);
                j_after(&u, steps, &w)
            };
            (shifted(h) - shifted(-h)) / (2.0 * h)
        };
        let h = 1e-4;
        let fd = (4.0 * d(h / 2.0) - d(h)) / 3.0;
        let rel = (ad - fd).abs() / fd.abs();
        println!("{steps} step(s): <grad, dir> = {ad:.15e}, extrapolated differences {fd:.15e}, relative {rel:.1e}");
        assert!(rel < 1e-9, "{steps} step(s): relative difference {rel:e}");
    }
}

#[test]
fn checkpointing_does_not_change_the_gradient() {
    let (u0, w) = (state(4), weights());
    let (_, a) = gradient(&u0, 5, Some(1), &w);
    for every in [Some(2), None, Some(5), Some(9)] {
        let (_, b) = gradient(&u0, 5, every, &w);
        assert!(
            a.data
                .iter()
                .zip(b.data.iter())
                .all(|(x, y)| x.to_bits() == y.to_bits()),
            "every = {every:?}"
        );
    }
}

#[test]
fn the_objective_cotangent_may_have_any_layout_but_not_another_shape() {
    let (u0, w) = (state(6), weights());
    let (_, a) = gradient(&u0, 2, None, &w);
    // The same cotangent stored with the box axis fastest (Fortran order).
    let mut f = ndarray::Array5::zeros(ndarray::ShapeBuilder::f(w.data.raw_dim()));
    f.assign(&w.data);
    assert!(!f.is_standard_layout());
    let w_f = Boxes {
        data: f,
        vars: w.vars.clone(),
    };
    let mut e = Evolution::new(setup(), u0.clone(), 0.0, 0).unwrap();
    let (_, b) = e
        .gradient(2, None, |e| Ok((objective(e, &w), w_f.clone())))
        .unwrap();
    assert!(a
        .data
        .iter()
        .zip(b.data.iter())
        .all(|(x, y)| x.to_bits() == y.to_bits()));
    // A cotangent of one box too few is an error naming it.
    let short = Boxes {
        data: w.data.slice(ndarray::s![1.., .., .., .., ..]).to_owned(),
        vars: w.vars.clone(),
    };
    let mut e = Evolution::new(setup(), u0, 0.0, 0).unwrap();
    let err = e
        .gradient(2, None, |e| Ok((objective(e, &w), short.clone())))
        .unwrap_err()
        .to_string();
    assert!(err.contains("cotangent the objective returned"), "{err}");
}
