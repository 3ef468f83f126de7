//! Emission of a DAG as straight-line code: one `let` per operation, in topological order,
//! with products that feed a single sum fused into a multiply-add. The same schedule is
//! written in two dialects: Rust generic over `gr_core::Real`, and WGSL in `f64` or `f32`.

use std::fmt::Write;

use crate::dag::{Dag, Op, N};

/// Where a root value goes: `target = value`.
pub struct Sink {
    /// The place, e.g. `out[3]`.
    pub target: String,
    /// The value.
    pub node: N,
}

/// Straight-line code and its floating-point operation count (an FMA counts 2).
pub struct Body {
    /// The statements.
    pub code: String,
    /// Floating-point operations per evaluation.
    pub flops: usize,
}

/// How one target language spells the operations.
pub trait Dialect {
    /// A constant.
    fn konst(&self, v: f64) -> String;
    /// A leaf: input value, derivative slot, parameter or output cotangent.
    fn leaf(&self, op: &Op) -> String;
    /// `p · q + c`.
    fn fma(&self, p: &str, q: &str, c: &str) -> String;
    /// A call of a named function (`sqrt`, `abs`, `max`, `exp`, `ln`, `signum0`, `ge01`).
    fn call(&self, f: &str, args: &[String]) -> String;
}

/// Rust, generic over `S: gr_core::Real`, reading the slices `u`, `d1`, `d2`, `params`,
/// `out_bar`, `out_weight`.
pub struct Rust;

impl Dialect for Rust {
    fn konst(&self, v: f64) -> String {
        format!("<S as ::gr_core::Real>::from_f64({})", lit(v))
    }
    fn leaf(&self, op: &Op) -> String {
        match *op {
            Op::Input(k) => format!("u[{k}]"),
            Op::D1(k) => format!("d1[{k}]"),
            Op::D2(k) => format!("d2[{k}]"),
            Op::Param(k) => format!("<S as ::gr_core::Real>::from_f64(params[{k}])"),
            Op::OutBar(k) => format!("out_bar[{k}]"),
            Op::OutWeight(k) => format!("<S as ::gr_core::Real>::from_f64(out_weight[{k}])"),
            _ => unreachable!("not a leaf"),
        }
    }
    fn fma(&self, p: &str, q: &str, c: &str) -> String {
        format!("::gr_core::Real::mul_add({p}, {q}, {c})")
    }
    fn call(&self, f: &str, args: &[String]) -> String {
        format!("::gr_core::Real::{f}({})", args.join(", "))
    }
}

/// Writes an `f64` as a Rust expression that reproduces it exactly.
pub fn lit(v: f64) -> String {
    let s = format!("{:?}f64", v.abs());
    if v.is_sign_negative() {
        format!("(-{s})")
    } else {
        s
    }
}

/// Emits the statements computing every sink.
pub fn emit(dag: &Dag, sinks: &[Sink], d: &dyn Dialect) -> Body {
    let n = dag.ops.len();
    let mut live = vec![false; n];
    let mut stack: Vec<N> = sinks.iter().map(|s| s.node).collect();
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
    for s in sinks {
        uses[s.node as usize] += 1;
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
    // Each root is stored right after its value is computed, so that it need not stay live
    // (in a register, or spilled) until the end.
    let mut stores: Vec<Vec<&str>> = vec![Vec::new(); n];
    for s in sinks {
        stores[s.node as usize].push(&s.target);
    }
    let mut code = String::new();
    let mut flops = 0;
    let v = |x: N| format!("v{x}");
    for (i, op) in dag.ops.iter().enumerate() {
        if !live[i] || inlined[i] {
            continue;
        }
        let (expr, f) = if let Some((m, neg_m, c, neg_c)) = fused[i] {
            let Op::Mul(p, q) = dag.ops[m as usize] else {
                unreachable!("fused a product")
            };
            let p = if neg_m { format!("-{}", v(p)) } else { v(p) };
            let c = if neg_c { format!("-{}", v(c)) } else { v(c) };
            (d.fma(&p, &v(q), &c), 2)
        } else {
            match *op {
                Op::Const(b) => (d.konst(f64::from_bits(b)), 0),
                Op::Input(_)
                | Op::D1(_)
                | Op::D2(_)
                | Op::Param(_)
                | Op::OutBar(_)
                | Op::OutWeight(_)
                | Op::Var(_) => (d.leaf(op), 0),
                Op::Add(a, b) => (format!("{} + {}", v(a), v(b)), 1),
                Op::Sub(a, b) => (format!("{} - {}", v(a), v(b)), 1),
                Op::Mul(a, b) => (format!("{} * {}", v(a), v(b)), 1),
                Op::Recip(a) => (format!("{} / {}", d.konst(1.0), v(a)), 1),
                Op::Neg(a) => (format!("-{}", v(a)), 0),
                Op::Sqrt(a) => (d.call("sqrt", &[v(a)]), 1),
                Op::Abs(a) => (d.call("abs", &[v(a)]), 0),
                Op::Max(a, b) => (d.call("max", &[v(a), v(b)]), 1),
                Op::Exp(a) => (d.call("exp", &[v(a)]), 1),
                Op::Ln(a) => (d.call("ln", &[v(a)]), 1),
                Op::Sign(a) => (d.call("signum0", &[v(a)]), 0),
                Op::Ge01(a, b) => (d.call("ge01", &[v(a), v(b)]), 0),
            }
        };
        flops += f;
        let _ = writeln!(code, "let v{i} = {expr};");
        for target in &stores[i] {
            let _ = writeln!(code, "{target} = v{i};");
        }
    }
    Body { code, flops }
}
