//! The Rust side of emission: the kernel type and its `PointKernel` impl, as tokens (with
//! the WGSL shaders embedded as string literals). Every path goes through the kernel's crate
//! path (`crate = PATH;`, `::gr_core` by default).

use proc_macro2::{Literal, Span, TokenStream};
use quote::{format_ident, quote};

use super::wgsl::{self, Layout, Precision};
use super::{schedule, Value};
use crate::adjoint::AdjointRoots;
use crate::ast::KernelDef;
use crate::dag::{Dag, Op, N};
use crate::expand::Expansion;
use crate::functions::Kind;

/// An `f64` as a literal that reproduces it exactly (a negative one as `-` and a literal);
/// the infinities and NaN by name.
fn lit(v: f64) -> TokenStream {
    if v.is_nan() {
        return quote!(f64::NAN);
    }
    let magnitude = if v.is_infinite() {
        quote!(f64::INFINITY)
    } else {
        // `{:?}` writes the shortest form that reads back as the same `f64`.
        let l = syn::LitFloat::new(&format!("{:?}f64", v.abs()), Span::call_site());
        quote!(#l)
    };
    if v.is_sign_negative() {
        quote!(-#magnitude)
    } else {
        magnitude
    }
}

/// An index or a count, as an unsuffixed integer literal.
fn int(n: usize) -> Literal {
    Literal::usize_unsuffixed(n)
}

/// Straight-line Rust computing every sink, `(place, node)`, and its operation count.
/// The code reads the slices `u`, `d1`, `d2`, `params`, `out_bar`, `out_weight` and is generic
/// over `S: Real`.
fn body(dag: &Dag, sinks: &[(TokenStream, N)], krate: &TokenStream) -> (TokenStream, usize) {
    let nodes: Vec<N> = sinks.iter().map(|s| s.1).collect();
    let sched = schedule(dag, &nodes);
    let v = |x: N| format_ident!("v{}", x);
    let neg = |x: N, n: bool| {
        let x = v(x);
        if n {
            quote!(-#x)
        } else {
            quote!(#x)
        }
    };
    let konst = |c: f64| {
        let l = lit(c);
        quote!(<S as #krate::Real>::from_f64(#l))
    };
    let mut code = TokenStream::new();
    for step in &sched.steps {
        let expr = match &step.value {
            Value::Fma {
                p,
                neg_p,
                q,
                c,
                neg_c,
            } => {
                let (p, q, c) = (neg(*p, *neg_p), v(*q), neg(*c, *neg_c));
                quote!(#krate::Real::mul_add(#p, #q, #c))
            }
            Value::Const(c) => konst(*c),
            Value::Leaf(op) => match *op {
                Op::Input(k) => {
                    let k = int(k.into());
                    quote!(u[#k])
                }
                Op::D1(k) => {
                    let k = int(k.into());
                    quote!(d1[#k])
                }
                Op::D2(k) => {
                    let k = int(k.into());
                    quote!(d2[#k])
                }
                Op::Param(k) => {
                    let k = int(k.into());
                    quote!(<S as #krate::Real>::from_f64(params[#k]))
                }
                Op::OutBar(k) => {
                    let k = int(k.into());
                    quote!(out_bar[#k])
                }
                Op::OutWeight(k) => {
                    let k = int(k.into());
                    quote!(<S as #krate::Real>::from_f64(out_weight[#k]))
                }
                _ => unreachable!("not a leaf of the Rust code"),
            },
            Value::Add(a, b) => {
                let (a, b) = (v(*a), v(*b));
                quote!(#a + #b)
            }
            Value::Sub(a, b) => {
                let (a, b) = (v(*a), v(*b));
                quote!(#a - #b)
            }
            Value::Mul(a, b) => {
                let (a, b) = (v(*a), v(*b));
                quote!(#a * #b)
            }
            Value::Recip(a) => {
                let (one, a) = (konst(1.0), v(*a));
                quote!(#one / #a)
            }
            Value::Neg(a) => {
                let a = v(*a);
                quote!(-#a)
            }
            Value::Call(f, args) => {
                let Kind::Op { rust, .. } = f.spec().kind else {
                    unreachable!("a lowered function has no node of its own")
                };
                let method = format_ident!("{}", rust);
                let args = args.iter().map(|&a| v(a));
                quote!(#krate::Real::#method(#(#args),*))
            }
        };
        let var = v(step.node);
        code.extend(quote!(let #var = #expr;));
        for &k in &step.stores {
            let place = &sinks[k].0;
            code.extend(quote!(#place = #var;));
        }
    }
    (code, sched.flops)
}

/// The kernel type and its `PointKernel` impl. `roots` are the cotangents of the adjoint
/// with quadratic seeds (the Rust one), `wgsl_roots` those with plain seeds (the shaders'),
/// `zero` the constant 0 (the value of a structurally zero cotangent).
pub fn kernel(
    def: &KernelDef,
    expansion: &Expansion,
    roots: &AdjointRoots,
    wgsl_roots: &AdjointRoots,
    zero: N,
) -> TokenStream {
    let Expansion { ex, outputs } = expansion;
    let krate = &def.krate;
    let dag = &ex.dag;
    let inputs: Vec<String> = ex.fields.iter().flat_map(|f| f.comp_names()).collect();
    let (nu, nd1, nd2, no, np) = (
        inputs.len(),
        ex.d1_slots.len(),
        ex.d2_slots.len(),
        outputs.len(),
        def.params.len(),
    );
    let out_nodes: Vec<N> = outputs.iter().map(|o| o.1).collect();
    let out_sinks = || {
        outputs.iter().enumerate().map(|(k, o)| {
            let k = int(k);
            (quote!(out[#k]), o.1)
        })
    };
    let (fcode, fwd_flops) = body(dag, &out_sinks().collect::<Vec<_>>(), krate);
    let mut adj_sinks: Vec<(TokenStream, N)> = out_sinks().collect();
    for (slice, list) in [
        ("u_bar", &roots.u),
        ("d1_bar", &roots.d1),
        ("d2_bar", &roots.d2),
    ] {
        // Every entry is written (a structurally zero cotangent as 0), so the caller needs
        // no zeroing.
        let slice = format_ident!("{}", slice);
        for (k, r) in list.iter().enumerate() {
            let k = int(k);
            adj_sinks.push((quote!(#slice[#k]), r.unwrap_or(zero)));
        }
    }
    let (acode, adj_flops) = body(dag, &adj_sinks, krate);

    let name = &def.name;
    let name_s = name.to_string();
    let layout = Layout {
        n_in: nu,
        d1: &ex.d1_slots,
        d2: &ex.d2_slots,
        n_params: np,
        n_out: no,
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
    let shaders = |p: Precision| match wgsl::obstacle(p, dag, &all_roots) {
        Some(why) => {
            let why = format!("kernel {name_s} {why}");
            quote!(Err(#why))
        }
        None => {
            let forward = wgsl::forward(p, &layout, &name_s, dag, &out_nodes);
            let adjoint = wgsl::adjoint(
                p,
                &layout,
                &name_s,
                dag,
                &wgsl_roots.u,
                &wgsl_roots.d1,
                &wgsl_roots.d2,
            );
            let gather = wgsl::gather(p, &layout, &name_s);
            quote!(Ok(#krate::WgslShaders { forward: #forward, adjoint: #adjoint, gather: #gather }))
        }
    };
    let (wgsl_f64, wgsl_f32) = (shaders(Precision::F64), shaders(Precision::F32));
    let order = format_ident!("{}", if def.order == 6 { "Sixth" } else { "Fourth" });
    let out_names = outputs.iter().map(|o| &o.0);
    let params = def.params.iter().map(|p| p.name.to_string());
    let defaults = def.params.iter().map(|p| lit(p.default));
    let d1 = ex.d1_slots.iter().map(|&(i, a, kind)| {
        let (i, a) = (int(i.into()), int(a.into()));
        let kind = format_ident!("{kind:?}");
        quote!(#krate::D1Slot { input: #i, axis: #a, kind: #krate::D1Kind::#kind })
    });
    let d2 = ex.d2_slots.iter().map(|&(i, a, b)| {
        let (i, a, b) = (int(i.into()), int(a.into()), int(b.into()));
        quote!(#krate::D2Slot { input: #i, a: #a, b: #b })
    });
    let gamma_sources = &ex.gamma_sources;
    let (nu, nd1, nd2, no, np) = (int(nu), int(nd1), int(nd2), int(no), int(np));
    let attrs = &def.attrs;
    let vis = &def.vis;
    quote! {
        #(#attrs)*
        #[derive(Clone, Copy, Debug, Default)]
        #vis struct #name;

        // `unused_variables`: a kernel need not read every slice it is given (no parameters,
        // no second derivatives, ...).
        #[allow(unused_variables)]
        impl #krate::PointKernel for #name {
            const INFO: #krate::KernelInfo = #krate::KernelInfo {
                name: #name_s,
                inputs: &[#(#inputs),*],
                outputs: &[#(#out_names),*],
                params: &[#(#params),*],
                param_defaults: &[#(#defaults),*],
                d1: &[#(#d1),*],
                d2: &[#(#d2),*],
                order: #krate::StencilOrder::#order,
                gamma_sources: &[#(#gamma_sources),*],
                forward_ops: #fwd_flops,
                adjoint_ops: #adj_flops,
                wgsl_f64: #wgsl_f64,
                wgsl_f32: #wgsl_f32,
            };

            #[inline(always)]
            fn forward<S: #krate::Real>(u: &[S], d1: &[S], d2: &[S], params: &[f64], out: &mut [S]) {
                let (u, d1, d2, params, out) =
                    (&u[..#nu], &d1[..#nd1], &d2[..#nd2], &params[..#np], &mut out[..#no]);
                #fcode
            }

            #[inline(always)]
            fn adjoint<S: #krate::Real>(
                u: &[S], d1: &[S], d2: &[S], params: &[f64], out_bar: &[S], out_weight: &[f64],
                out: &mut [S], u_bar: &mut [S], d1_bar: &mut [S], d2_bar: &mut [S],
            ) {
                let (u, d1, d2, params, out_bar, out_weight, out) = (
                    &u[..#nu], &d1[..#nd1], &d2[..#nd2], &params[..#np], &out_bar[..#no],
                    &out_weight[..#no], &mut out[..#no],
                );
                let (u_bar, d1_bar, d2_bar) =
                    (&mut u_bar[..#nu], &mut d1_bar[..#nd1], &mut d2_bar[..#nd2]);
                #acode
            }
        }

        // Declares the dump directory to rustc's tracking of the environment: the crate is
        // rebuilt (and its kernels dumped) when `GR_KERNEL_DUMP_DIR` changes.
        const _: ::core::option::Option<&str> = ::core::option_env!("GR_KERNEL_DUMP_DIR");
    }
}
