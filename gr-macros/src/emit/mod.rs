//! Emission, the pipeline's last stage: the DAG as straight-line code, one `let` per
//! operation in topological order, with products that feed a single sum fused into a
//! multiply-add. [`schedule`] decides that code once; [`rust`] writes it as Rust tokens
//! (the `PointKernel` impl, generic over `gr_core::Real`) and [`wgsl`] as the text of the
//! WGSL shaders, in `f64` or `f32`.

pub mod rust;
pub mod wgsl;
pub mod wgsl_math;

use crate::dag::{Dag, Op, N};
use crate::functions::{Kind, F};

/// How one node's value is computed.
pub enum Value {
    /// `±p · q ± c` (a product fused into the sum that uses it).
    Fma {
        /// The first factor, negated when `neg_p`.
        p: N,
        /// Whether `p` is negated.
        neg_p: bool,
        /// The second factor.
        q: N,
        /// The addend, negated when `neg_c`.
        c: N,
        /// Whether `c` is negated.
        neg_c: bool,
    },
    /// A constant.
    Const(f64),
    /// A leaf: input value, derivative slot, parameter or output cotangent.
    Leaf(Op),
    /// `a + b`.
    Add(N, N),
    /// `a − b`.
    Sub(N, N),
    /// `a · b`.
    Mul(N, N),
    /// `1 / a`.
    Recip(N),
    /// `−a`.
    Neg(N),
    /// A built-in function.
    Call(F, Vec<N>),
}

/// One statement: `let v{node} = value;`, then the stores of the sinks it computes.
pub struct Step {
    /// The node computed (its variable is `v{node}`).
    pub node: N,
    /// How.
    pub value: Value,
    /// The indices of the sinks that receive it, stored right after it is computed (so that
    /// it need not stay live until the end).
    pub stores: Vec<usize>,
}

/// Straight-line code and its floating-point operation count (an FMA counts 2).
pub struct Schedule {
    /// The statements, in order.
    pub steps: Vec<Step>,
    /// Floating-point operations per evaluation.
    pub flops: usize,
}

/// The statements computing the nodes `sinks` (sink `k` receives `sinks[k]`).
pub fn schedule(dag: &Dag, sinks: &[N]) -> Schedule {
    let n = dag.ops.len();
    let mut live = vec![false; n];
    let mut stack: Vec<N> = sinks.to_vec();
    while let Some(x) = stack.pop() {
        if !live[x as usize] {
            live[x as usize] = true;
            stack.extend(dag.ops[x as usize].args());
        }
    }
    let mut uses = vec![0u32; n];
    for (i, op) in dag.ops.iter().enumerate() {
        if live[i] {
            for a in op.args() {
                uses[a as usize] += 1;
            }
        }
    }
    for &s in sinks {
        uses[s as usize] += 1;
    }
    let is_mul = |x: N| matches!(dag.ops[x as usize], Op::Mul(..));
    let single_mul = |x: N| uses[x as usize] == 1 && is_mul(x);
    // Decide the fusions first: every sum with a product operand becomes a `mul_add`
    // (preferring a product that has no other use); a product whose uses are all fused is
    // never computed on its own.
    // fused[i] = (product, negate the product, other operand, negate the other operand).
    let mut fused: Vec<Option<(N, bool, N, bool)>> = vec![None; n];
    let mut fused_uses = vec![0u32; n];
    for i in 0..n {
        if !live[i] {
            continue;
        }
        let f = match dag.ops[i] {
            Op::Add(a, b) if single_mul(a) => Some((a, false, b, false)),
            Op::Add(a, b) if single_mul(b) => Some((b, false, a, false)),
            Op::Sub(a, b) if single_mul(b) => Some((b, true, a, false)),
            Op::Sub(a, b) if single_mul(a) => Some((a, false, b, true)),
            Op::Add(a, b) if is_mul(a) => Some((a, false, b, false)),
            Op::Add(a, b) if is_mul(b) => Some((b, false, a, false)),
            Op::Sub(a, b) if is_mul(b) => Some((b, true, a, false)),
            Op::Sub(a, b) if is_mul(a) => Some((a, false, b, true)),
            _ => None,
        };
        if let Some((m, ..)) = f {
            fused_uses[m as usize] += 1;
        }
        fused[i] = f;
    }
    let inlined: Vec<bool> = (0..n)
        .map(|i| fused_uses[i] > 0 && fused_uses[i] == uses[i])
        .collect();
    let mut stores: Vec<Vec<usize>> = vec![Vec::new(); n];
    for (k, &s) in sinks.iter().enumerate() {
        stores[s as usize].push(k);
    }
    let mut steps = Vec::new();
    let mut flops = 0;
    for (i, op) in dag.ops.iter().enumerate() {
        if !live[i] || inlined[i] {
            continue;
        }
        let (value, f) = if let Some((m, neg_p, c, neg_c)) = fused[i] {
            let Op::Mul(p, q) = dag.ops[m as usize] else {
                unreachable!("fused a product")
            };
            (
                Value::Fma {
                    p,
                    neg_p,
                    q,
                    c,
                    neg_c,
                },
                2,
            )
        } else {
            match *op {
                Op::Const(b) => (Value::Const(f64::from_bits(b)), 0),
                Op::Input(_)
                | Op::D1(_)
                | Op::D2(_)
                | Op::Param(_)
                | Op::OutBar(_)
                | Op::OutWeight(_)
                | Op::Var(_) => (Value::Leaf(*op), 0),
                Op::Add(a, b) => (Value::Add(a, b), 1),
                Op::Sub(a, b) => (Value::Sub(a, b), 1),
                Op::Mul(a, b) => (Value::Mul(a, b), 1),
                Op::Recip(a) => (Value::Recip(a), 1),
                Op::Neg(a) => (Value::Neg(a), 0),
                Op::F1(f, a) => (Value::Call(f, vec![a]), call_flops(f)),
                Op::F2(f, a, b) => (Value::Call(f, vec![a, b]), call_flops(f)),
            }
        };
        flops += f;
        steps.push(Step {
            node: i as N,
            value,
            stores: std::mem::take(&mut stores[i]),
        });
    }
    Schedule { steps, flops }
}

fn call_flops(f: F) -> usize {
    match f.spec().kind {
        Kind::Op { flops, .. } => flops,
        Kind::Lowered(_) => unreachable!("a lowered function has no node of its own"),
    }
}
