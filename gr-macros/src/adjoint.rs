//! Reverse-mode source transformation of the forward DAG: the adjoint is built as more nodes
//! of the same hash-consed DAG, so it is CSE'd together with the forward values it reuses.
//!
//! The built-in functions' derivative rules (and subgradients) are those of their table,
//! [`crate::functions`]. Parameters are constants of the kernel and get no cotangent.

use crate::dag::{Dag, Op, N};

/// Cotangents of the kernel's inputs, as DAG nodes (`None`: structurally zero).
pub struct AdjointRoots {
    /// Cotangent of each input value.
    pub u: Vec<Option<N>>,
    /// Cotangent of each first-derivative slot.
    pub d1: Vec<Option<N>>,
    /// Cotangent of each second-derivative slot.
    pub d2: Vec<Option<N>>,
}

/// The plain seeds: output `k` has the cotangent `OutBar(k)`.
pub fn plain_seeds(dag: &mut Dag, n_out: usize) -> Vec<N> {
    (0..n_out).map(|k| dag.leaf(Op::OutBar(k as u16))).collect()
}

/// The seeds of a linear plus quadratic function of the outputs, `Σ OutBar(k) · o_k + ½ Σ
/// OutWeight(k) · o_k²`: output `k` has the cotangent `OutBar(k) + OutWeight(k) · o_k`.
pub fn quadratic_seeds(dag: &mut Dag, outputs: &[N]) -> Vec<N> {
    outputs
        .iter()
        .enumerate()
        .map(|(k, &o)| {
            let bar = dag.leaf(Op::OutBar(k as u16));
            let w = dag.leaf(Op::OutWeight(k as u16));
            let wo = dag.mul(w, o);
            dag.add(bar, wo)
        })
        .collect()
}

/// Builds the adjoint of `outputs`, output `k` seeded with the cotangent `seeds[k]` (a node
/// that is held constant: no cotangent flows through it).
pub fn adjoint(
    dag: &mut Dag,
    outputs: &[N],
    seeds: &[N],
    n_u: usize,
    n_d1: usize,
    n_d2: usize,
) -> AdjointRoots {
    let n_fwd = dag.ops.len();
    let mut contrib: Vec<Vec<N>> = vec![Vec::new(); n_fwd];
    for (&o, &seed) in outputs.iter().zip(seeds) {
        contrib[o as usize].push(seed);
    }
    let mut roots = AdjointRoots {
        u: vec![None; n_u],
        d1: vec![None; n_d1],
        d2: vec![None; n_d2],
    };
    for n in (0..n_fwd).rev() {
        if contrib[n].is_empty() {
            continue;
        }
        let terms = std::mem::take(&mut contrib[n]);
        let bar = dag.chain(&terms);
        if dag.konst(bar) == Some(0.0) {
            continue;
        }
        let node = n as N;
        let mut push = |dag: &mut Dag, to: N, v: N| {
            if dag.konst(v) != Some(0.0) {
                contrib[to as usize].push(v);
            }
            let _ = dag;
        };
        match dag.ops[n] {
            Op::Const(_) | Op::Param(_) | Op::OutBar(_) | Op::OutWeight(_) | Op::Var(_) => {}
            Op::Input(i) => roots.u[i as usize] = Some(bar),
            Op::D1(s) => roots.d1[s as usize] = Some(bar),
            Op::D2(s) => roots.d2[s as usize] = Some(bar),
            Op::Add(a, b) => {
                push(dag, a, bar);
                push(dag, b, bar);
            }
            Op::Sub(a, b) => {
                push(dag, a, bar);
                let nb = dag.neg(bar);
                push(dag, b, nb);
            }
            Op::Mul(a, b) => {
                let va = dag.mul(bar, b);
                push(dag, a, va);
                let vb = dag.mul(bar, a);
                push(dag, b, vb);
            }
            Op::Recip(a) => {
                // d(1/a) = −(1/a)² da
                let r2 = dag.mul(node, node);
                let t = dag.mul(bar, r2);
                let v = dag.neg(t);
                push(dag, a, v);
            }
            Op::Neg(a) => {
                let v = dag.neg(bar);
                push(dag, a, v);
            }
            Op::F1(f, a) => {
                if let Some(v) = dag.derivative(f, node, &[a], 0, bar) {
                    push(dag, a, v);
                }
            }
            Op::F2(f, a, b) => {
                if let Some(va) = dag.derivative(f, node, &[a, b], 0, bar) {
                    push(dag, a, va);
                }
                if let Some(vb) = dag.derivative(f, node, &[a, b], 1, bar) {
                    push(dag, b, vb);
                }
            }
        }
    }
    roots
}
