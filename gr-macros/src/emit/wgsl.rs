//! WGSL compute shaders of a kernel, from the same DAG as the Rust code: the forward pass,
//! the pointwise adjoint, and the transposed stencils in gather form (each input point
//! collects from its neighbours: no atomics).
//!
//! Binding layout (group 0), shared by the three shaders:
//! - 0 `data: array<P>` (read): the boxes, axes (box, variable, x, y, z);
//! - 1 `imeta: array<u32>` (read): `[n, n_boxes, n_vars, ghost, n_interior]`, then the
//!   variable index of each kernel input, then the first tap of each derivative slot (d1
//!   slots, then d2 slots, plus one end marker), then 3 `i32` offsets (x, y, z) per tap;
//! - 2 `fmeta: array<P>` (read): the parameters, then the scale (1/dx or 1/dx²) of each
//!   slot, then the weight of each tap;
//! - forward: 3 `out: array<P>` (write), axes (box, output, x, y, z) over the interior;
//! - adjoint: 3 `out_bar` (read, like `out`), 4 `grad` (write, like `data`, zeroed by the
//!   host), 5 `slot_bar` (write), axes (slot, box, x, y, z) over the interior;
//! - gather: 3 `slot_bar` (read), 4 `grad` (read-write).
//!
//! Dispatch: one invocation per point, workgroups of 64, `id = gid.x + gid.y · 64 · nwg.x`.
//! The stencil taps come from the host (`gr_core::Stencil`), so the weights are defined once.
//!
//! In `f64` the transcendental functions are the polyfills of [`wgsl_math`], written after the
//! bindings of the shaders that call them.

use std::fmt::Write;

use super::wgsl_math::{self, Polyfill};
use super::{schedule, Value};
use crate::dag::{Dag, Op, N};
use crate::expand::D1Kind;
use crate::functions::Kind;

/// Floating-point type of a shader.
#[derive(Clone, Copy, PartialEq, Eq)]
pub enum Precision {
    /// `f64` (needs `SHADER_F64`; the transcendental functions are polyfills).
    F64,
    /// `f32`.
    F32,
}

impl Precision {
    fn ty(self) -> &'static str {
        match self {
            Precision::F64 => "f64",
            Precision::F32 => "f32",
        }
    }
}

struct Wgsl(Precision);

impl Wgsl {
    fn lit(&self, v: f64) -> String {
        let body = match self.0 {
            Precision::F64 => format!("{:?}lf", v.abs()),
            Precision::F32 => format!("{:?}f", v.abs() as f32),
        };
        if v.is_sign_negative() {
            format!("(-{body})")
        } else {
            body
        }
    }
}

impl Wgsl {
    fn leaf(&self, op: &Op) -> String {
        match *op {
            Op::Input(k) => format!("u{k}"),
            Op::D1(k) => format!("a{k}"),
            Op::D2(k) => format!("b{k}"),
            Op::Param(k) => format!("fmeta[{k}u]"),
            Op::OutBar(k) => format!("ob{k}"),
            _ => unreachable!("not a leaf of a shader"),
        }
    }

    /// The statements computing every sink, `(target, node)`, one per line, and the
    /// polyfills they call.
    fn code(&self, dag: &Dag, sinks: &[(String, N)]) -> (String, Vec<&'static Polyfill>) {
        let nodes: Vec<N> = sinks.iter().map(|s| s.1).collect();
        let v = |x: N| format!("v{x}");
        let neg = |x: N, n: bool| if n { format!("-{}", v(x)) } else { v(x) };
        let mut code = String::new();
        let mut polyfills = Vec::new();
        for step in schedule(dag, &nodes).steps {
            let expr = match &step.value {
                Value::Fma {
                    p,
                    neg_p,
                    q,
                    c,
                    neg_c,
                } => format!("fma({}, {}, {})", neg(*p, *neg_p), v(*q), neg(*c, *neg_c)),
                Value::Const(c) => self.lit(*c),
                Value::Leaf(op) => self.leaf(op),
                Value::Add(a, b) => format!("{} + {}", v(*a), v(*b)),
                Value::Sub(a, b) => format!("{} - {}", v(*a), v(*b)),
                Value::Mul(a, b) => format!("{} * {}", v(*a), v(*b)),
                Value::Recip(a) => format!("{} / {}", self.lit(1.0), v(*a)),
                Value::Neg(a) => format!("-{}", v(*a)),
                Value::Call(f, args) => {
                    let Kind::Op { wgsl, wgsl_f64, .. } = f.spec().kind else {
                        unreachable!("a lowered function has no node of its own")
                    };
                    let args: Vec<String> = args.iter().map(|&a| v(a)).collect();
                    match wgsl_f64.filter(|_| self.0 == Precision::F64) {
                        Some(p) => {
                            polyfills.push(p);
                            format!("{}({})", p.name, args.join(", "))
                        }
                        None => wgsl(&args, &self.lit(0.0), &self.lit(1.0)),
                    }
                }
            };
            let _ = writeln!(code, "let v{} = {expr};", step.node);
            for &k in &step.stores {
                let _ = writeln!(code, "{} = v{};", sinks[k].0, step.node);
            }
        }
        (code, polyfills)
    }
}

/// What a kernel looks like to the shader generator.
pub struct Layout<'a> {
    /// Number of input components.
    pub n_in: usize,
    /// First-derivative slots (input, axis, stencil).
    pub d1: &'a [(u16, u8, D1Kind)],
    /// Second-derivative slots (input, a, b).
    pub d2: &'a [(u16, u8, u8)],
    /// Number of parameters.
    pub n_params: usize,
    /// Number of outputs.
    pub n_out: usize,
}

impl Layout<'_> {
    fn n_slots(&self) -> usize {
        self.d1.len() + self.d2.len()
    }
    fn slot_input(&self, s: usize) -> u16 {
        if s < self.d1.len() {
            self.d1[s].0
        } else {
            self.d2[s - self.d1.len()].0
        }
    }
    /// Offsets into `imeta` and `fmeta`.
    fn bases(&self) -> (usize, usize, usize, usize) {
        let tap_begin = 5 + self.n_in;
        let taps = tap_begin + self.n_slots() + 1;
        let scales = self.n_params;
        let weights = scales + self.n_slots();
        (tap_begin, taps, scales, weights)
    }
}

/// Why the DAG part reachable from `roots` has no shader in precision `p`, if it has none: a
/// constant out of the precision's range.
pub fn obstacle(p: Precision, dag: &Dag, roots: &[N]) -> Option<String> {
    let mut seen = vec![false; dag.ops.len()];
    let mut stack: Vec<N> = roots.to_vec();
    while let Some(x) = stack.pop() {
        if std::mem::replace(&mut seen[x as usize], true) {
            continue;
        }
        let op = dag.ops[x as usize];
        if let Op::Const(b) = op {
            let v = f64::from_bits(b);
            let finite = match p {
                Precision::F64 => v.is_finite(),
                Precision::F32 => (v as f32).is_finite(),
            };
            if !finite {
                return Some(format!(
                    "has the constant {v:e}, which is out of the range of {}: run it on the CPU",
                    p.ty()
                ));
            }
        }
        stack.extend(op.args());
    }
    None
}

fn header(p: Precision, l: &Layout, what: &str, name: &str) -> String {
    let t = p.ty();
    let (tb, tt, sc, fw) = l.bases();
    format!(
        r#"// {name}: {what} ({t}), generated by gr-macros from the kernel's DAG.
@group(0) @binding(0) var<storage, read> data: array<{t}>;
@group(0) @binding(1) var<storage, read> imeta: array<u32>;
@group(0) @binding(2) var<storage, read> fmeta: array<{t}>;

fn tap(t: u32, axis: u32) -> i32 {{
    return bitcast<i32>(imeta[{tt}u + 3u * t + axis]);
}}

// Derivative slot `s` at the point whose value of the slot's input is data[pc], summed as
// differences from that value (the weights sum to 0; nearby values differ exactly).
fn slot_sum(s: u32, pc: u32, n: i32) -> {t} {{
    let centre = data[pc];
    var acc = {zero};
    for (var t = imeta[{tb}u + s]; t < imeta[{tb}u + s + 1u]; t = t + 1u) {{
        let o = (tap(t, 0u) * n + tap(t, 1u)) * n + tap(t, 2u);
        acc = fma(fmeta[{fw}u + t], data[u32(i32(pc) + o)] - centre, acc);
    }}
    return acc * fmeta[{sc}u + s];
}}
"#,
        zero = Wgsl(p).lit(0.0),
    )
}

/// Prologue of the pointwise shaders: point indices, input values and derivative slots.
fn point_prologue(p: Precision, l: &Layout, loads_derivatives: bool) -> String {
    let mut c = String::from(
        "    let n = imeta[0]; let nb = imeta[1]; let nv = imeta[2]; let g = imeta[3]; let ni = imeta[4];
    let ni3 = ni * ni * ni; let n3 = n * n * n;
    let id = gid.x + gid.y * 64u * nwg.x;
    if (id >= nb * ni3) { return; }
    let b = id / ni3; let r = id % ni3;
    let xi = r / (ni * ni); let yi = (r / ni) % ni; let zi = r % ni;
    let p = ((xi + g) * n + (yi + g)) * n + (zi + g);
    let base = b * nv * n3;
",
    );
    for k in 0..l.n_in {
        let _ = writeln!(
            c,
            "    let c{k} = base + imeta[{}u] * n3 + p;\n    let u{k} = data[c{k}];",
            5 + k
        );
    }
    if loads_derivatives {
        for s in 0..l.n_slots() {
            let v = if s < l.d1.len() {
                format!("a{s}")
            } else {
                format!("b{}", s - l.d1.len())
            };
            let _ = writeln!(
                c,
                "    let {v} = slot_sum({s}u, c{}, i32(n));",
                l.slot_input(s)
            );
        }
    }
    let _ = p;
    c
}

const ENTRY: &str = "@compute @workgroup_size(64)\nfn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {\n";

/// The forward shader: one invocation per interior point.
pub fn forward(p: Precision, l: &Layout, name: &str, dag: &Dag, outputs: &[N]) -> String {
    let t = p.ty();
    let sinks: Vec<(String, N)> = outputs
        .iter()
        .enumerate()
        .map(|(k, &o)| (format!("out[(b * {}u + {k}u) * ni3 + r]", l.n_out), o))
        .collect();
    let (code, polyfills) = Wgsl(p).code(dag, &sinks);
    let mut s = header(p, l, "forward", name);
    let _ = writeln!(
        s,
        "@group(0) @binding(3) var<storage, read_write> out: array<{t}>;"
    );
    s.push_str(&wgsl_math::prelude(&polyfills));
    s.push('\n');
    s.push_str(ENTRY);
    s.push_str(&point_prologue(p, l, true));
    s.push_str(&indent(&code));
    s.push_str("}\n");
    s
}

/// The pointwise adjoint: cotangents of the input values (written to `grad` at the point)
/// and of every derivative slot (written to `slot_bar`).
pub fn adjoint(
    p: Precision,
    l: &Layout,
    name: &str,
    dag: &Dag,
    u: &[Option<N>],
    d1: &[Option<N>],
    d2: &[Option<N>],
) -> String {
    let t = p.ty();
    let mut sinks = Vec::new();
    let mut zeros = String::new();
    for (k, r) in u.iter().enumerate() {
        if let Some(n) = r {
            sinks.push((format!("grad[c{k}]"), *n));
        }
    }
    for (s_, r) in d1.iter().chain(d2).enumerate() {
        let target = format!("slot_bar[({s_}u * nb + b) * ni3 + r]");
        match r {
            Some(n) => sinks.push((target, *n)),
            None => {
                let _ = writeln!(zeros, "    {target} = {};", Wgsl(p).lit(0.0));
            }
        }
    }
    let (code, polyfills) = Wgsl(p).code(dag, &sinks);
    let mut s = header(p, l, "pointwise adjoint", name);
    let _ = writeln!(
        s,
        "@group(0) @binding(3) var<storage, read> out_bar: array<{t}>;\n@group(0) @binding(4) var<storage, read_write> grad: array<{t}>;\n@group(0) @binding(5) var<storage, read_write> slot_bar: array<{t}>;"
    );
    s.push_str(&wgsl_math::prelude(&polyfills));
    s.push('\n');
    s.push_str(ENTRY);
    s.push_str(&point_prologue(p, l, true));
    for k in 0..l.n_out {
        let _ = writeln!(
            s,
            "    let ob{k} = out_bar[(b * {}u + {k}u) * ni3 + r];",
            l.n_out
        );
    }
    s.push_str(&indent(&code));
    s.push_str(&zeros);
    s.push_str("}\n");
    s
}

/// The transposed stencils in gather form: every point of every box collects, for each
/// input, Σ_slots Σ_taps w · slot_bar[point − tap] over the interior.
pub fn gather(p: Precision, l: &Layout, name: &str) -> String {
    let t = p.ty();
    let zero = Wgsl(p).lit(0.0);
    let (tb, _, sc, fw) = l.bases();
    let mut s = header(p, l, "adjoint gather", name);
    let _ = writeln!(
        s,
        r#"@group(0) @binding(3) var<storage, read> slot_bar: array<{t}>;
@group(0) @binding(4) var<storage, read_write> grad: array<{t}>;

fn gather_slot(s: u32, b: u32, nb: u32, ni: i32, qx: i32, qy: i32, qz: i32) -> {t} {{
    var acc = {zero};
    for (var t = imeta[{tb}u + s]; t < imeta[{tb}u + s + 1u]; t = t + 1u) {{
        let x = qx - tap(t, 0u); let y = qy - tap(t, 1u); let z = qz - tap(t, 2u);
        if (x >= 0 && y >= 0 && z >= 0 && x < ni && y < ni && z < ni) {{
            let i = ((s * nb + b) * u32(ni) * u32(ni) * u32(ni)) + (u32(x) * u32(ni) + u32(y)) * u32(ni) + u32(z);
            acc = fma(fmeta[{fw}u + t], slot_bar[i], acc);
        }}
    }}
    return acc * fmeta[{sc}u + s];
}}
"#
    );
    s.push_str(ENTRY);
    s.push_str(
        "    let n = imeta[0]; let nb = imeta[1]; let nv = imeta[2]; let g = i32(imeta[3]); let ni = i32(imeta[4]);
    let n3 = n * n * n;
    let id = gid.x + gid.y * 64u * nwg.x;
    if (id >= nb * n3) { return; }
    let b = id / n3; let q = id % n3;
    let qx = i32(q / (n * n)) - g; let qy = i32((q / n) % n) - g; let qz = i32(q % n) - g;
",
    );
    for k in 0..l.n_in {
        let slots: Vec<usize> = (0..l.n_slots())
            .filter(|&s_| l.slot_input(s_) as usize == k)
            .collect();
        if slots.is_empty() {
            continue;
        }
        let terms: Vec<String> = slots
            .iter()
            .map(|s_| format!("gather_slot({s_}u, b, nb, ni, qx, qy, qz)"))
            .collect();
        let _ = writeln!(
            s,
            "    let i{k} = (b * nv + imeta[{}u]) * n3 + q;\n    grad[i{k}] = grad[i{k}] + {};",
            5 + k,
            terms.join(" + ")
        );
    }
    s.push_str("}\n");
    s
}

fn indent(code: &str) -> String {
    code.lines().map(|l| format!("    {l}\n")).collect()
}
