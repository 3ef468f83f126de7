//! The scalar DAG: every component of every equation, expanded, hash-consed (so common
//! subexpressions across all outputs are shared) and constant-folded.

use std::collections::HashMap;

use crate::functions::{Kind, F};

/// Index of a node in the [`Dag`].
pub type N = u32;

/// One scalar operation.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Op {
    /// A constant (stored as its bit pattern so that it can be hashed).
    Const(u64),
    /// Value of input component `i` at the point.
    Input(u16),
    /// First-derivative slot `s`.
    D1(u16),
    /// Second-derivative slot `s`.
    D2(u16),
    /// Run-time parameter `p`.
    Param(u16),
    /// Cotangent of output `o` (only in adjoint DAGs).
    OutBar(u16),
    /// Run-time weight of output `o` in the quadratic part of the adjoint's seed (only in
    /// adjoint DAGs).
    OutWeight(u16),
    /// Variable `k` of a `diff(expr, x)`: stands for `x` while `expr` is expanded, and is
    /// replaced by the value of `x` once `expr` is differentiated (never emitted).
    Var(u32),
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
    /// A built-in function of one argument ([`crate::functions`]).
    F1(F, N),
    /// A built-in function of two arguments.
    F2(F, N, N),
}

impl Op {
    /// The operands of the operation.
    pub fn args(&self) -> Vec<N> {
        match *self {
            Op::Const(_)
            | Op::Input(_)
            | Op::D1(_)
            | Op::D2(_)
            | Op::Param(_)
            | Op::OutBar(_)
            | Op::OutWeight(_)
            | Op::Var(_) => {
                vec![]
            }
            Op::Recip(a) | Op::Neg(a) | Op::F1(_, a) => vec![a],
            Op::Add(a, b) | Op::Sub(a, b) | Op::Mul(a, b) | Op::F2(_, a, b) => vec![a, b],
        }
    }
}

/// A hash-consed DAG of scalar operations. Nodes are created after their operands, so the
/// node order is a topological order.
#[derive(Default)]
pub struct Dag {
    /// The operations, indexed by node.
    pub ops: Vec<Op>,
    map: HashMap<Op, N>,
    /// Whether a constant that is not finite (an infinity, a NaN) was made.
    pub non_finite: bool,
}

impl Dag {
    fn intern(&mut self, op: Op) -> N {
        if let Some(&n) = self.map.get(&op) {
            return n;
        }
        let n = self.ops.len() as N;
        self.ops.push(op);
        self.map.insert(op, n);
        n
    }

    /// The constant value of a node, if it is one.
    pub fn konst(&self, n: N) -> Option<f64> {
        match self.ops[n as usize] {
            Op::Const(b) => Some(f64::from_bits(b)),
            _ => None,
        }
    }

    /// A constant node.
    pub fn c(&mut self, v: f64) -> N {
        // One zero: -0.0 and 0.0 behave the same in every sum and product formed here.
        let v = if v == 0.0 { 0.0 } else { v };
        self.non_finite |= !v.is_finite();
        self.intern(Op::Const(v.to_bits()))
    }

    /// A leaf node (input, derivative slot, parameter, output cotangent).
    pub fn leaf(&mut self, op: Op) -> N {
        self.intern(op)
    }

    fn is(&self, n: N, v: f64) -> bool {
        self.konst(n) == Some(v)
    }

    /// `a + b`, simplified.
    pub fn add(&mut self, a: N, b: N) -> N {
        match (self.konst(a), self.konst(b)) {
            (Some(x), Some(y)) => return self.c(x + y),
            (Some(0.0), _) => return b,
            (_, Some(0.0)) => return a,
            _ => {}
        }
        if let Op::Neg(nb) = self.ops[b as usize] {
            return self.sub(a, nb);
        }
        if let Op::Neg(na) = self.ops[a as usize] {
            return self.sub(b, na);
        }
        let (a, b) = if a <= b { (a, b) } else { (b, a) };
        self.intern(Op::Add(a, b))
    }

    /// `a − b`, simplified.
    pub fn sub(&mut self, a: N, b: N) -> N {
        if a == b {
            return self.c(0.0);
        }
        match (self.konst(a), self.konst(b)) {
            (Some(x), Some(y)) => return self.c(x - y),
            (_, Some(0.0)) => return a,
            (Some(0.0), _) => return self.neg(b),
            _ => {}
        }
        if let Op::Neg(nb) = self.ops[b as usize] {
            return self.add(a, nb);
        }
        if let Op::Neg(na) = self.ops[a as usize] {
            let s = self.add(na, b);
            return self.neg(s);
        }
        self.intern(Op::Sub(a, b))
    }

    /// `−a`, simplified.
    pub fn neg(&mut self, a: N) -> N {
        if let Some(x) = self.konst(a) {
            return self.c(-x);
        }
        match self.ops[a as usize] {
            Op::Neg(x) => x,
            Op::Sub(x, y) => self.sub(y, x),
            _ => self.intern(Op::Neg(a)),
        }
    }

    /// `a · b`, simplified (constants are moved to the left and folded).
    pub fn mul(&mut self, a: N, b: N) -> N {
        match (self.konst(a), self.konst(b)) {
            (Some(x), Some(y)) => return self.c(x * y),
            (Some(x), _) => return self.scale(x, b),
            (_, Some(y)) => return self.scale(y, a),
            _ => {}
        }
        match (self.ops[a as usize], self.ops[b as usize]) {
            (Op::Neg(x), Op::Neg(y)) => return self.mul(x, y),
            (Op::Neg(x), _) => {
                let m = self.mul(x, b);
                return self.neg(m);
            }
            (_, Op::Neg(y)) => {
                let m = self.mul(a, y);
                return self.neg(m);
            }
            _ => {}
        }
        let (a, b) = if a <= b { (a, b) } else { (b, a) };
        self.intern(Op::Mul(a, b))
    }

    fn scale(&mut self, x: f64, b: N) -> N {
        if x == 0.0 {
            return self.c(0.0);
        }
        if x == 1.0 {
            return b;
        }
        if x == -1.0 {
            return self.neg(b);
        }
        if x < 0.0 {
            let m = self.scale(-x, b);
            return self.neg(m);
        }
        // Fold nested constant factors: 2·(3·y) = 6·y.
        if let Op::Mul(p, q) = self.ops[b as usize] {
            if let Some(y) = self.konst(p) {
                let k = self.c(x * y);
                return self.intern(Op::Mul(k, q));
            }
        }
        if let Op::Neg(y) = self.ops[b as usize] {
            let m = self.scale(x, y);
            return self.neg(m);
        }
        let k = self.c(x);
        self.intern(Op::Mul(k, b))
    }

    /// `a / b` (as `a · (1/b)`, so that `1/b` is computed once however often `b` divides).
    pub fn div(&mut self, a: N, b: N) -> N {
        if let Some(y) = self.konst(b) {
            return self.scale(1.0 / y, a);
        }
        if self.is(a, 0.0) {
            return a;
        }
        let r = self.recip(b);
        self.mul(a, r)
    }

    /// `1 / a`.
    pub fn recip(&mut self, a: N) -> N {
        if let Some(x) = self.konst(a) {
            return self.c(1.0 / x);
        }
        match self.ops[a as usize] {
            Op::Recip(x) => x,
            Op::Neg(x) => {
                let r = self.recip(x);
                self.neg(r)
            }
            _ => self.intern(Op::Recip(a)),
        }
    }

    /// A call of the built-in function `f` (folded on constants, lowered where the table
    /// says so).
    pub fn call(&mut self, f: F, args: &[N]) -> N {
        let spec = f.spec();
        debug_assert_eq!(args.len(), spec.arity, "checked: arity of `{}`", spec.name);
        match spec.kind {
            Kind::Lowered(lower) => lower(self, args),
            Kind::Op { fold, .. } => {
                let consts: Option<Vec<f64>> = args.iter().map(|&a| self.konst(a)).collect();
                if let Some(x) = consts {
                    return self.c(fold(&x));
                }
                self.intern(match *args {
                    [a] => Op::F1(f, a),
                    [a, b] => Op::F2(f, a, b),
                    _ => unreachable!("functions take 1 or 2 arguments"),
                })
            }
        }
    }

    /// `seed · ∂node/∂args[k]` for a call node (`None`: zero, the function is piecewise
    /// constant).
    pub fn derivative(&mut self, f: F, node: N, args: &[N], k: usize, seed: N) -> Option<N> {
        match f.spec().kind {
            Kind::Op {
                chain: Some(rule), ..
            } => Some(rule(self, node, args, k, seed)),
            _ => None,
        }
    }

    /// Integer power by repeated multiplication (negative: of the reciprocal).
    pub fn powi(&mut self, a: N, n: i32) -> N {
        if n < 0 {
            let p = self.powi(a, -n);
            return self.recip(p);
        }
        match n {
            0 => self.c(1.0),
            1 => a,
            _ => {
                let h = self.powi(a, n / 2);
                let sq = self.mul(h, h);
                if n % 2 == 1 {
                    self.mul(sq, a)
                } else {
                    sq
                }
            }
        }
    }

    /// The nodes `root` depends on (itself included), in topological (index) order.
    fn cone(&self, root: N) -> Vec<N> {
        let mut seen = vec![false; self.ops.len()];
        let mut stack = vec![root];
        let mut out = Vec::new();
        while let Some(x) = stack.pop() {
            if !std::mem::replace(&mut seen[x as usize], true) {
                out.push(x);
                stack.extend(self.ops[x as usize].args());
            }
        }
        out.sort_unstable();
        out
    }

    /// `op` with its operands replaced by `a`, through the simplifying constructors.
    fn apply(&mut self, op: Op, a: &[N]) -> N {
        match op {
            Op::Add(..) => self.add(a[0], a[1]),
            Op::Sub(..) => self.sub(a[0], a[1]),
            Op::Mul(..) => self.mul(a[0], a[1]),
            Op::Recip(_) => self.recip(a[0]),
            Op::Neg(_) => self.neg(a[0]),
            Op::F1(f, _) | Op::F2(f, ..) => self.call(f, a),
            leaf => self.leaf(leaf),
        }
    }

    /// The derivative of `root` with respect to the leaf `var` (forward mode over the nodes
    /// `root` depends on; every other leaf is held fixed), with the derivative rules of
    /// [`crate::functions`].
    pub fn tangent(&mut self, root: N, var: N) -> N {
        let zero = self.c(0.0);
        let mut t: HashMap<N, N> = HashMap::new();
        for n in self.cone(root) {
            let op = self.ops[n as usize];
            let ta: Vec<N> = op.args().iter().map(|a| t[a]).collect();
            let d = if n == var {
                self.c(1.0)
            } else if ta.iter().all(|&x| x == zero) {
                zero
            } else {
                match op {
                    Op::Add(..) => self.add(ta[0], ta[1]),
                    Op::Sub(..) => self.sub(ta[0], ta[1]),
                    Op::Mul(a, b) => {
                        let p = self.mul(ta[0], b);
                        let q = self.mul(a, ta[1]);
                        self.add(p, q)
                    }
                    Op::Recip(_) => {
                        // d(1/a) = −(1/a)² da
                        let r2 = self.mul(n, n);
                        let m = self.mul(ta[0], r2);
                        self.neg(m)
                    }
                    Op::Neg(_) => self.neg(ta[0]),
                    Op::F1(f, x) => self.derivative(f, n, &[x], 0, ta[0]).unwrap_or(zero),
                    Op::F2(f, x, y) => {
                        match (
                            self.derivative(f, n, &[x, y], 0, ta[0]),
                            self.derivative(f, n, &[x, y], 1, ta[1]),
                        ) {
                            (Some(p), Some(q)) => self.add(p, q),
                            _ => zero,
                        }
                    }
                    // Leaves other than `var`.
                    _ => zero,
                }
            };
            t.insert(n, d);
        }
        t[&root]
    }

    /// `root` with the leaf `var` replaced by the node `value` (rebuilt through the
    /// simplifying constructors, so the result is hash-consed with the rest of the DAG).
    pub fn subst(&mut self, root: N, var: N, value: N) -> N {
        let mut m: HashMap<N, N> = HashMap::new();
        for n in self.cone(root) {
            let op = self.ops[n as usize];
            let args = op.args();
            let mapped: Vec<N> = args.iter().map(|a| m[a]).collect();
            let r = if n == var {
                value
            } else if mapped == args {
                n
            } else {
                self.apply(op, &mapped)
            };
            m.insert(n, r);
        }
        m[&root]
    }

    /// Sum of many nodes, as a balanced tree (shorter dependency chains than a left fold).
    pub fn sum(&mut self, terms: &[N]) -> N {
        let terms: Vec<N> = terms
            .iter()
            .copied()
            .filter(|&t| !self.is(t, 0.0))
            .collect();
        match terms.len() {
            0 => self.c(0.0),
            1 => terms[0],
            n => {
                let (l, r) = terms.split_at(n / 2);
                let a = self.sum(l);
                let b = self.sum(r);
                self.add(a, b)
            }
        }
    }

    /// Sum of many nodes as a chain, `((t0 + t1) + t2) + …`: each product among the terms
    /// then fuses into a multiply-add with the running sum (a balanced tree fuses only half
    /// of them), at the price of a longer dependency chain.
    pub fn chain(&mut self, terms: &[N]) -> N {
        // Terms that are not products first: a sum that starts with a product pays a plain
        // multiplication for it.
        let (mut order, products): (Vec<N>, Vec<N>) = terms
            .iter()
            .partition(|&&t| !matches!(self.ops[t as usize], Op::Mul(..)));
        order.extend(products);
        let mut acc = self.c(0.0);
        for t in order {
            acc = self.add(acc, t);
        }
        acc
    }
}
