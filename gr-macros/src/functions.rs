//! The DSL's built-in scalar functions, in one table: for each its name, arity, the method of
//! `gr_core::Real` the Rust code calls, its WGSL spelling, the polyfill of the `f64` shaders
//! where WGSL's own `f64` function is wrong, its constant folding and its derivative rule.
//! The checker, the expander, the DAG, the adjoint and both emitters read this table, so a
//! new function is one entry.

use crate::dag::{Dag, N};
use crate::emit::wgsl_math::{self, Polyfill};

/// Writes a call in WGSL: `(arguments, zero, one)` (the constants in the shader's precision).
pub type WgslSpelling = fn(&[String], &str, &str) -> String;

/// `seed · ∂f/∂args[k]` of the call `node = f(args)`, built in the DAG: the one rule both the
/// adjoint (seed = the cotangent) and `diff` (seed = the tangent of the argument) apply.
pub type ChainRule = fn(&mut Dag, N, &[N], usize, N) -> N;

/// How a function enters the DAG.
pub enum Kind {
    /// An operation of its own: one node per call.
    Op {
        /// The method of `gr_core::Real` the Rust code calls (`Real::sqrt(x)`).
        rust: &'static str,
        /// Its WGSL spelling (of the `f32` shaders only, where `wgsl_f64` is set).
        wgsl: WgslSpelling,
        /// The function the `f64` shaders call instead, where WGSL's own is wrong in `f64`
        /// (naga 30 emits invalid SPIR-V for the `f64` transcendentals); `None`: `wgsl` is
        /// right in both precisions.
        wgsl_f64: Option<&'static Polyfill>,
        /// Floating-point operations counted for one call.
        flops: usize,
        /// Its value on constant arguments.
        fold: fn(&[f64]) -> f64,
        /// Its derivative rule (`None`: piecewise constant, zero derivative almost
        /// everywhere).
        chain: Option<ChainRule>,
    },
    /// Written with other operations (e.g. `min(a, b) = −max(−a, −b)`).
    Lowered(fn(&mut Dag, &[N]) -> N),
}

/// One built-in scalar function.
pub struct Function {
    /// Its name.
    pub name: &'static str,
    /// Whether DSL code can call it (the others are made by the adjoint only).
    pub callable: bool,
    /// Number of arguments.
    pub arity: usize,
    /// Whether it takes a tensor and acts on each component (else its arguments are
    /// scalars).
    pub componentwise: bool,
    /// How it is computed.
    pub kind: Kind,
}

/// A function of [`FUNCTIONS`], by its position there.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct F(u8);

impl F {
    /// The function called `name`, callable from the DSL or not.
    pub fn named(name: &str) -> Option<F> {
        FUNCTIONS
            .iter()
            .position(|f| f.name == name)
            .map(|k| F(k as u8))
    }

    /// A function the macro itself relies on (present in the table by construction).
    pub fn builtin(name: &str) -> F {
        F::named(name).unwrap_or_else(|| unreachable!("`{name}` is in the function table"))
    }

    /// Its table entry.
    pub fn spec(self) -> &'static Function {
        &FUNCTIONS[self.0 as usize]
    }
}

/// The names of the functions DSL code can call, for error messages.
pub fn callable_names() -> Vec<&'static str> {
    FUNCTIONS
        .iter()
        .filter(|f| f.callable)
        .map(|f| f.name)
        .collect()
}

fn unary(f: &str, a: &[String]) -> String {
    format!("{f}({})", a[0])
}

/// The table. Subgradients: `abs` has the derivative `sign` (0 at 0), `max(a, b)` follows `a`
/// where `a ≥ b` (also the CPU's and the shaders' choice between equal values).
pub const FUNCTIONS: &[Function] = &[
    Function {
        name: "sqrt",
        callable: true,
        arity: 1,
        componentwise: false,
        kind: Kind::Op {
            rust: "sqrt",
            wgsl: |a, _, _| unary("sqrt", a),
            wgsl_f64: None,
            flops: 1,
            fold: |x| x[0].sqrt(),
            // d√a = da / (2√a)
            chain: Some(|d, n, _, _, s| {
                let two = d.add(n, n);
                d.div(s, two)
            }),
        },
    },
    Function {
        name: "abs",
        callable: true,
        arity: 1,
        componentwise: true,
        kind: Kind::Op {
            rust: "abs",
            wgsl: |a, _, _| unary("abs", a),
            wgsl_f64: None,
            flops: 0,
            fold: |x| x[0].abs(),
            chain: Some(|d, _, a, _, s| {
                let sign = d.call(F::builtin("sign"), &[a[0]]);
                d.mul(s, sign)
            }),
        },
    },
    Function {
        name: "exp",
        callable: true,
        arity: 1,
        componentwise: false,
        kind: Kind::Op {
            rust: "exp",
            wgsl: |a, _, _| unary("exp", a),
            wgsl_f64: Some(&wgsl_math::EXP),
            flops: 1,
            fold: |x| x[0].exp(),
            chain: Some(|d, n, _, _, s| d.mul(s, n)),
        },
    },
    Function {
        name: "ln",
        callable: true,
        arity: 1,
        componentwise: false,
        kind: Kind::Op {
            rust: "ln",
            wgsl: |a, _, _| unary("log", a),
            wgsl_f64: Some(&wgsl_math::LOG),
            flops: 1,
            fold: |x| x[0].ln(),
            chain: Some(|d, _, a, _, s| d.div(s, a[0])),
        },
    },
    Function {
        name: "pow",
        callable: true,
        arity: 2,
        componentwise: false,
        kind: Kind::Op {
            rust: "powf",
            wgsl: |a, _, _| format!("pow({}, {})", a[0], a[1]),
            wgsl_f64: Some(&wgsl_math::POW),
            flops: 1,
            fold: |x| x[0].powf(x[1]),
            // d(a^b) = b a^(b−1) da + ln(a) a^b db
            chain: Some(|d, n, a, k, s| {
                let g = if k == 0 {
                    let one = d.c(1.0);
                    let bm1 = d.sub(a[1], one);
                    let p = d.call(F::builtin("pow"), &[a[0], bm1]);
                    d.mul(a[1], p)
                } else {
                    let l = d.call(F::builtin("ln"), &[a[0]]);
                    d.mul(n, l)
                };
                d.mul(s, g)
            }),
        },
    },
    Function {
        name: "tanh",
        callable: true,
        arity: 1,
        componentwise: false,
        kind: Kind::Op {
            rust: "tanh",
            // Clamped: some drivers compute tanh through exp, which overflows in f32 (and
            // tanh(±20) is ±1 in f32 already).
            wgsl: |a, _, _| format!("tanh(clamp({}, -20.0, 20.0))", a[0]),
            wgsl_f64: Some(&wgsl_math::TANH),
            flops: 1,
            fold: |x| x[0].tanh(),
            // d tanh(a) = (1 − tanh²(a)) da
            chain: Some(|d, n, _, _, s| {
                let one = d.c(1.0);
                let t2 = d.mul(n, n);
                let g = d.sub(one, t2);
                d.mul(s, g)
            }),
        },
    },
    Function {
        name: "max",
        callable: true,
        arity: 2,
        componentwise: false,
        kind: Kind::Op {
            rust: "max",
            // The CPU semantics exactly: `a` when a >= b (also for NaN comparisons).
            wgsl: |a, _, _| format!("select({}, {}, {} >= {})", a[1], a[0], a[0], a[1]),
            wgsl_f64: None,
            flops: 1,
            fold: |x| x[0].max(x[1]),
            chain: Some(|d, _, a, k, s| {
                let ga = d.call(F::builtin("ge01"), &[a[0], a[1]]);
                if k == 0 {
                    d.mul(s, ga)
                } else {
                    let one = d.c(1.0);
                    let gb = d.sub(one, ga);
                    d.mul(s, gb)
                }
            }),
        },
    },
    Function {
        name: "min",
        callable: true,
        arity: 2,
        componentwise: false,
        kind: Kind::Lowered(|d, a| {
            let (nx, ny) = (d.neg(a[0]), d.neg(a[1]));
            let m = d.call(F::builtin("max"), &[nx, ny]);
            d.neg(m)
        }),
    },
    Function {
        name: "sign",
        callable: false,
        arity: 1,
        componentwise: false,
        kind: Kind::Op {
            rust: "signum0",
            wgsl: |a, zero, one| {
                format!(
                    "select(select({zero}, -{one}, {x} < {zero}), {one}, {x} > {zero})",
                    x = a[0]
                )
            },
            wgsl_f64: None,
            flops: 0,
            fold: |x| {
                if x[0] > 0.0 {
                    1.0
                } else if x[0] < 0.0 {
                    -1.0
                } else {
                    0.0
                }
            },
            chain: None,
        },
    },
    Function {
        name: "ge01",
        callable: false,
        arity: 2,
        componentwise: false,
        kind: Kind::Op {
            rust: "ge01",
            wgsl: |a, zero, one| format!("select({zero}, {one}, {} >= {})", a[0], a[1]),
            wgsl_f64: None,
            flops: 0,
            fold: |x| if x[0] >= x[1] { 1.0 } else { 0.0 },
            chain: None,
        },
    },
];
