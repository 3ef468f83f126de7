//! Forward mode through whole evolutions: a reference RK4 written here, point by point on
//! `num_dual::Dual64`, with the generated right-hand side's pointwise function, the stencils'
//! tap lists, periodic wrapping and its own algebraic fixes, gives the directional derivative
//! of `J = Σ λ · u` after K steps; the reverse mode of `Evolution::gradient` (the generated
//! adjoint, the transposed stencils, the ghost fill's adjoint, the fixes' closed-form adjoint
//! and the checkpointed replay) must agree with it to 1e-10.

use gr_core::ccz4_rhs::{rhs_kernel, Ccz4Rhs, Formulation};
use gr_core::evolve::{Boundaries, Evolution, Fixes, Setup, UniformGrid};
use gr_core::rng::SplitMix64;
use gr_core::{Boxes, PointKernel, Real, Stencil};
use num_dual::Dual64;

const CELLS: [usize; 3] = [8, 4, 4];
const BOX: usize = 4;
const DX: f64 = 0.1;

fn setup() -> Setup {
    let mut rhs = rhs_kernel(Formulation::Ccz4).call();
    for (name, value) in [("shift_advec_coeff", 1.0), ("sigma", 0.3)] {
        rhs = rhs.param(name, value).unwrap();
    }
    Setup {
        grid: UniformGrid::new(CELLS, DX, [0.0; 3], BOX).unwrap(),
        boundaries: Boundaries::periodic(),
        fixes: Fixes {
            unit_det_h: true,
            ..Fixes::default()
        },
        rhs,
        dt_multiplier: 0.25,
    }
}

/// Flat space with a shift away from 0 (where the upwind stencils switch) and noise of
/// 1e-3 on every variable, as a function of (variable, cell).
fn initial(var: &str, rng: &mut SplitMix64) -> f64 {
    let base = match var {
        "chi" | "h11" | "h22" | "h33" | "lapse" => 1.0,
        "shift1" => 0.1,
        "shift2" => 0.08,
        "shift3" => -0.06,
        _ => 0.0,
    };
    base + rng.uniform(-1e-3, 1e-3)
}

/// The state of the reference: `[variable][cell]`, variables in the kernel's input order,
/// cells `(x · ny + y) · nz + z` of the periodic grid.
type State<S> = Vec<Vec<S>>;

fn n_cells() -> usize {
    CELLS.iter().product()
}

fn cell_of(c: [i64; 3]) -> usize {
    let w = |i: usize| c[i].rem_euclid(CELLS[i] as i64) as usize;
    (w(0) * CELLS[1] + w(1)) * CELLS[2] + w(2)
}

fn cell_index(i: usize) -> [i64; 3] {
    let z = i % CELLS[2];
    let y = (i / CELLS[2]) % CELLS[1];
    [(i / (CELLS[1] * CELLS[2])) as i64, y as i64, z as i64]
}

fn var(name: &str) -> usize {
    Ccz4Rhs::INFO
        .inputs
        .iter()
        .position(|v| *v == name)
        .unwrap()
}

/// `scale · Σ w · f[c + offset]` with periodic wrapping.
fn apply<S: Real>(st: &Stencil, f: &[S], c: [i64; 3]) -> S {
    let mut acc = S::from_f64(0.0);
    for &(o, w) in st.taps() {
        let q = [0, 1, 2].map(|a| c[a] + i64::from(o[a]));
        acc += f[cell_of(q)] * S::from_f64(w);
    }
    acc * S::from_f64(st.scale())
}

/// The right-hand side `[output][cell]` of the generated kernel, one point at a time.
fn rhs<S: Real>(u: &State<S>, params: &[f64]) -> State<S> {
    let info = &Ccz4Rhs::INFO;
    let d1: Vec<(usize, Stencil)> = info
        .d1
        .iter()
        .map(|d| (d.input, Stencil::of_d1(info.order, d, DX).unwrap()))
        .collect();
    let d2: Vec<(usize, Stencil)> = info
        .d2
        .iter()
        .map(|d| (d.input, Stencil::of_d2(info.order, d, DX).unwrap()))
        .collect();
    let mut out = vec![vec![S::from_f64(0.0); n_cells()]; info.outputs.len()];
    let mut o = vec![S::from_f64(0.0); info.outputs.len()];
    for i in 0..n_cells() {
        let c = cell_index(i);
        let point: Vec<S> = u.iter().map(|f| f[i]).collect();
        let a: Vec<S> = d1.iter().map(|(v, st)| apply(st, &u[*v], c)).collect();
        let b: Vec<S> = d2.iter().map(|(v, st)| apply(st, &u[*v], c)).collect();
        Ccz4Rhs::forward(&point, &a, &b, params, &mut o);
        for (k, &x) in o.iter().enumerate() {
            out[k][i] = x;
        }
    }
    out
}

/// The fixes of [`setup`] at every cell, written out here: `h ← h / det(h)^{1/3}`,
/// `A ← A / det(h)^{1/3}`, then `A ← A − h tr(A) / 3` (the floors of χ and α are 1e-4, far
/// below this state, so they do nothing).
fn fix<S: Real>(u: &mut State<S>) {
    let comps = ["11", "12", "13", "22", "23", "33"];
    let h: Vec<usize> = comps.iter().map(|c| var(&format!("h{c}"))).collect();
    let a: Vec<usize> = comps.iter().map(|c| var(&format!("A{c}"))).collect();
    let full =
        |v: &[S]| -> [[S; 3]; 3] { [[v[0], v[1], v[2]], [v[1], v[3], v[4]], [v[2], v[4], v[5]]] };
    (0..n_cells()).for_each(|i| {
        let hv: Vec<S> = h.iter().map(|&k| u[k][i]).collect();
        let m = full(&hv);
        let det = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
        let s = det.powf(S::from_f64(-1.0 / 3.0));
        for k in h.iter().chain(&a) {
            u[*k][i] *= s;
        }
        let hv: Vec<S> = h.iter().map(|&k| u[k][i]).collect();
        let av: Vec<S> = a.iter().map(|&k| u[k][i]).collect();
        let (m, am) = (full(&hv), full(&av));
        // The inverse of a unit-determinant matrix is its cofactor matrix.
        let cof = |r: usize, c: usize| {
            let (r1, r2, c1, c2) = ((r + 1) % 3, (r + 2) % 3, (c + 1) % 3, (c + 2) % 3);
            m[r1][c1] * m[r2][c2] - m[r1][c2] * m[r2][c1]
        };
        let mut trace = S::from_f64(0.0);
        for (r, row) in am.iter().enumerate() {
            for (c, &x) in row.iter().enumerate() {
                trace += cof(c, r) * x;
            }
        }
        for (&ak, &hk) in a.iter().zip(&hv) {
            u[ak][i] -= hk * trace * S::from_f64(1.0 / 3.0);
        }
    });
}

/// `steps` RK4 steps of the reference (the stages of GRTeclyn's RK4, the fixes before every
/// right-hand side and after the step).
fn evolve<S: Real>(mut u: State<S>, steps: usize, dt: f64, params: &[f64]) -> State<S> {
    let axpy = |y: &State<S>, c: f64, k: &State<S>| -> State<S> {
        y.iter()
            .zip(k)
            .map(|(a, b)| {
                a.iter()
                    .zip(b)
                    .map(|(&x, &d)| x + S::from_f64(c) * d)
                    .collect()
            })
            .collect()
    };
    for _ in 0..steps {
        fix(&mut u);
        let k1 = rhs(&u, params);
        let mut y2 = axpy(&u, 0.5 * dt, &k1);
        fix(&mut y2);
        let k2 = rhs(&y2, params);
        let mut y3 = axpy(&u, 0.5 * dt, &k2);
        fix(&mut y3);
        let k3 = rhs(&y3, params);
        let mut y4 = axpy(&u, dt, &k3);
        fix(&mut y4);
        let k4 = rhs(&y4, params);
        let sum: State<S> = (0..k1.len())
            .map(|o| {
                (0..n_cells())
                    .map(|i| k1[o][i] + S::from_f64(2.0) * (k2[o][i] + k3[o][i]) + k4[o][i])
                    .collect()
            })
            .collect();
        u = axpy(&u, dt / 6.0, &sum);
    }
    fix(&mut u);
    u
}

/// `[variable][cell]` of the valid cells of an evolution's state.
fn cells_of(boxes: &Boxes, grid: &UniformGrid, g: usize) -> State<f64> {
    (0..boxes.vars.len())
        .map(|v| {
            (0..n_cells())
                .map(|i| {
                    let c = cell_index(i).map(|x| x as usize);
                    let (b, l) = grid.locate(c);
                    boxes.data[[b, v, l[0] + g, l[1] + g, l[2] + g]]
                })
                .collect()
        })
        .collect()
}

#[test]
fn reverse_mode_of_evolution_equals_forward_mode_through_it() {
    let setup = setup();
    let grid = setup.grid;
    let params = setup.rhs.parameters().values().to_vec();
    let inputs = Ccz4Rhs::INFO.inputs;
    let g = Ccz4Rhs::INFO.ghost();
    let mut rng = SplitMix64(3);
    let u0: State<f64> = inputs
        .iter()
        .map(|v| (0..n_cells()).map(|_| initial(v, &mut rng)).collect())
        .collect();
    let direction: State<f64> = inputs
        .iter()
        .map(|_| (0..n_cells()).map(|_| rng.uniform(-1.0, 1.0)).collect())
        .collect();
    let lambda: State<f64> = inputs
        .iter()
        .map(|_| (0..n_cells()).map(|_| rng.uniform(-1.0, 1.0)).collect())
        .collect();

    // The state of `gr`'s evolution: the same values in boxes with ghosts (filled by it).
    let m = BOX + 2 * g;
    let mut boxes = Boxes::new(
        gr_core::ndarray::Array5::zeros((grid.n_boxes(), inputs.len(), m, m, m)),
        inputs.iter().map(|s| s.to_string()).collect(),
    )
    .unwrap();
    let mut lambda_boxes = boxes.clone();
    for (v, (f, l)) in u0.iter().zip(&lambda).enumerate() {
        for i in 0..n_cells() {
            let (b, c) = grid.locate(cell_index(i).map(|x| x as usize));
            boxes.data[[b, v, c[0] + g, c[1] + g, c[2] + g]] = f[i];
            lambda_boxes.data[[b, v, c[0] + g, c[1] + g, c[2] + g]] = l[i];
        }
    }

    for (steps, every) in [(1, None), (4, Some(2))] {
        let mut e = Evolution::new(setup.clone(), boxes.clone(), 0.0, 0).unwrap();
        let dt = e.dt();
        let (j, grad) = e
            .gradient(steps, every, |e| {
                let u = cells_of(e.state(), &grid, g);
                let j = u
                    .iter()
                    .flatten()
                    .zip(lambda.iter().flatten())
                    .map(|(a, b)| a * b)
                    .sum();
                Ok((j, lambda_boxes.clone()))
            })
            .unwrap();
        let reverse: f64 = cells_of(&grad, &grid, g)
            .iter()
            .flatten()
            .zip(direction.iter().flatten())
            .map(|(a, b)| a * b)
            .sum();

        let dual: State<Dual64> = u0
            .iter()
            .zip(&direction)
            .map(|(f, d)| f.iter().zip(d).map(|(&a, &b)| Dual64::new(a, b)).collect())
            .collect();
        let end = evolve(dual, steps, dt, &params);
        let (j_ref, forward) = end
            .iter()
            .flatten()
            .zip(lambda.iter().flatten())
            .fold((0.0, 0.0), |(j, d), (u, l)| (j + u.re * l, d + u.eps * l));

        println!(
            "{steps} step(s): J = {j:.15e} (reference {j_ref:.15e}), dJ·v reverse {reverse:.15e}, forward {forward:.15e}"
        );
        // The two evolutions are the same arithmetic up to rounding (stencils summed in
        // another order, the fixes written differently).
        assert!(
            (j - j_ref).abs() <= 1e-12 * j.abs(),
            "{steps} step(s): J = {j} but the reference gives {j_ref}"
        );
        assert!(
            (reverse - forward).abs() <= 1e-10 * forward.abs(),
            "{steps} step(s): reverse mode {reverse} vs forward mode {forward} (relative {:e})",
            (reverse - forward).abs() / forward.abs()
        );
    }
}
