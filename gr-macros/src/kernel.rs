//! Putting a kernel together: expansion, adjoint, emission and the generated impl.

use proc_macro2::TokenStream;
use syn::{Error, Result};

use crate::adjoint::{adjoint, plain_seeds, quadratic_seeds};
use crate::ast::Stmt;
use crate::dag::N;
use crate::emit::{emit, Rust, Sink};
use crate::emit_wgsl::{self, Layout, Precision};
use crate::expand::Expander;
use crate::parse::parse_kernel;

fn comp_suffix(rank: usize, k: usize) -> String {
    let mut digits = vec![0; rank];
    let mut kk = k;
    for d in digits.iter_mut().rev() {
        *d = kk % 3 + 1;
        kk /= 3;
    }
    digits.iter().map(|d| d.to_string()).collect()
}

/// Generates the kernel type and its `PointKernel` impl from the macro input.
pub fn generate(input: TokenStream) -> Result<TokenStream> {
    let def = parse_kernel(input)?;
    let mut ex = Expander::new(&def)?;
    let mut outputs: Vec<(String, N)> = Vec::new();
    for st in &def.stmts {
        let st = match st {
            Stmt::Fn(f) => {
                ex.function(f)?;
                continue;
            }
            Stmt::Assign(a) => a,
        };
        let t = ex.statement(&st.name, &st.idx, &st.rhs, st.is_let)?;
        if !st.is_let {
            let rank = st.idx.len();
            let name = st.name.to_string();
            let names: Vec<String> = (0..t.comps.len())
                .map(|k| format!("{name}{}", comp_suffix(rank, k)))
                .collect();
            if let Some(dup) = names.iter().find(|n| outputs.iter().any(|(o, _)| o == *n)) {
                let msg = if *dup == name {
                    format!("output `{name}` is defined twice")
                } else {
                    format!(
                        "output `{name}` is defined twice: its component `{dup}` already exists"
                    )
                };
                return Err(Error::new(st.name.span(), msg));
            }
            for (k, &c) in t.comps.iter().enumerate() {
                outputs.push((format!("{name}{}", comp_suffix(rank, k)), c));
            }
        }
    }
    if outputs.is_empty() {
        return Err(Error::new(
            def.name.span(),
            "the kernel has no outputs: write at least one equation without `let`",
        ));
    }
    let inputs: Vec<String> = ex.fields.iter().flat_map(|f| f.comp_names()).collect();
    let (nu, nd1, nd2, no, np) = (
        inputs.len(),
        ex.d1_slots.len(),
        ex.d2_slots.len(),
        outputs.len(),
        def.params.len(),
    );

    let out_nodes: Vec<N> = outputs.iter().map(|o| o.1).collect();
    let fwd_sinks: Vec<Sink> = outputs
        .iter()
        .enumerate()
        .map(|(k, o)| Sink {
            target: format!("out[{k}]"),
            node: o.1,
        })
        .collect();
    let fwd = emit(&ex.dag, &fwd_sinks, &Rust);

    // The shaders' adjoint takes the output cotangents as given; the Rust one also has the
    // quadratic seeds (a loss of the outputs in the same pass as their values).
    let plain = plain_seeds(&mut ex.dag, no);
    let wgsl_roots = adjoint(&mut ex.dag, &out_nodes, &plain, nu, nd1, nd2);
    let seeds = quadratic_seeds(&mut ex.dag, &out_nodes);
    let roots = adjoint(&mut ex.dag, &out_nodes, &seeds, nu, nd1, nd2);
    let mut adj_sinks: Vec<Sink> = outputs
        .iter()
        .enumerate()
        .map(|(k, o)| Sink {
            target: format!("out[{k}]"),
            node: o.1,
        })
        .collect();
    for (name, list) in [
        ("u_bar", &roots.u),
        ("d1_bar", &roots.d1),
        ("d2_bar", &roots.d2),
    ] {
        // Every entry is written (a structurally zero cotangent as 0), so the caller needs
        // no zeroing.
        for (k, r) in list.iter().enumerate() {
            let node = match r {
                Some(n) => *n,
                None => ex.dag.c(0.0),
            };
            adj_sinks.push(Sink {
                target: format!("{name}[{k}]"),
                node,
            });
        }
    }
    let adj = emit(&ex.dag, &adj_sinks, &Rust);

    let name = def.name.to_string();
    let layout = Layout {
        n_in: nu,
        d1: &ex.d1_slots,
        d2: &ex.d2_slots,
        n_params: np,
        n_out: no,
    };
    let wgsl = |p: Precision| {
        format!(
            "::gr_core::WgslShaders {{ forward: {:?}, adjoint: {:?}, gather: {:?} }}",
            emit_wgsl::forward(p, &layout, &name, &ex.dag, &out_nodes),
            emit_wgsl::adjoint(
                p,
                &layout,
                &name,
                &ex.dag,
                &wgsl_roots.u,
                &wgsl_roots.d1,
                &wgsl_roots.d2,
            ),
            emit_wgsl::gather(p, &layout, &name),
        )
    };
    let all_roots: Vec<N> = roots
        .u
        .iter()
        .chain(&roots.d1)
        .chain(&roots.d2)
        .flatten()
        .copied()
        .chain(out_nodes.iter().copied())
        .collect();
    let wgsl_f64 = match emit_wgsl::f64_obstacle(&ex.dag, &all_roots) {
        None => format!("Ok({})", wgsl(Precision::F64)),
        Some(f) => format!("Err({:?})", format!("kernel {name} uses `{f}`, which WGSL has no correct f64 version of (naga 30 emits invalid SPIR-V for f64 transcendentals): run it on the CPU, or in f32 on the GPU")),
    };
    let wgsl_f32 = format!("Ok({})", wgsl(Precision::F32));
    let order = if def.order == 6 { "Sixth" } else { "Fourth" };
    let strs = |v: &[String]| {
        v.iter()
            .map(|s| format!("{s:?}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let d1 = ex
        .d1_slots
        .iter()
        .map(|(i, a)| format!("::gr_core::D1Slot {{ input: {i}, axis: {a} }}"))
        .collect::<Vec<_>>()
        .join(", ");
    let d2 = ex
        .d2_slots
        .iter()
        .map(|(i, a, b)| format!("::gr_core::D2Slot {{ input: {i}, a: {a}, b: {b} }}"))
        .collect::<Vec<_>>()
        .join(", ");
    let out_names: Vec<String> = outputs.iter().map(|o| o.0.clone()).collect();
    let params: Vec<String> = def.params.iter().map(|p| p.to_string()).collect();
    let defaults = vec!["0.0"; def.params.len()].join(", ");
    let attrs: String = def.attrs.iter().map(|a| a.to_string() + "\n").collect();
    let vis = def.vis.to_string();
    let code = format!(
        r#"{attrs}#[derive(Clone, Copy, Debug, Default)]
{vis} struct {name};

#[allow(unused_variables, unused_parens, clippy::all)]
impl ::gr_core::PointKernel for {name} {{
    const INFO: ::gr_core::KernelInfo = ::gr_core::KernelInfo {{
        name: {name:?},
        inputs: &[{inputs}],
        outputs: &[{outs}],
        params: &[{params}],
        param_defaults: &[{defaults}],
        d1: &[{d1}],
        d2: &[{d2}],
        order: ::gr_core::StencilOrder::{order},
        gamma_sources: &[{gs}],
        forward_ops: {ff},
        adjoint_ops: {af},
        wgsl_f64: {wgsl_f64},
        wgsl_f32: {wgsl_f32},
    }};

    fn forward<S: ::gr_core::Real>(u: &[S], d1: &[S], d2: &[S], params: &[f64], out: &mut [S]) {{
        let (u, d1, d2, params, out) = (&u[..{nu}], &d1[..{nd1}], &d2[..{nd2}], &params[..{np}], &mut out[..{no}]);
{fcode}    }}

    fn adjoint<S: ::gr_core::Real>(
        u: &[S], d1: &[S], d2: &[S], params: &[f64], out_bar: &[S], out_weight: &[f64],
        out: &mut [S], u_bar: &mut [S], d1_bar: &mut [S], d2_bar: &mut [S],
    ) {{
        let (u, d1, d2, params, out_bar, out_weight, out) = (&u[..{nu}], &d1[..{nd1}], &d2[..{nd2}], &params[..{np}], &out_bar[..{no}], &out_weight[..{no}], &mut out[..{no}]);
        let (u_bar, d1_bar, d2_bar) = (&mut u_bar[..{nu}], &mut d1_bar[..{nd1}], &mut d2_bar[..{nd2}]);
{acode}    }}
}}
"#,
        inputs = strs(&inputs),
        outs = strs(&out_names),
        params = strs(&params),
        gs = strs(&ex.gamma_sources),
        ff = fwd.flops,
        af = adj.flops,
        fcode = fwd.code,
        acode = adj.code,
    );
    if let Ok(dir) = std::env::var("GR_KERNEL_DUMP_DIR") {
        let path = std::path::Path::new(&dir).join(format!("{name}.rs"));
        if let Err(e) = std::fs::create_dir_all(&dir).and_then(|_| std::fs::write(&path, &code)) {
            return Err(Error::new(
                def.name.span(),
                format!("GR_KERNEL_DUMP_DIR: cannot write {}: {e}", path.display()),
            ));
        }
    }
    code.parse::<TokenStream>().map_err(|e| {
        Error::new(
            def.name.span(),
            format!("internal error: generated code does not parse: {e}"),
        )
    })
}
