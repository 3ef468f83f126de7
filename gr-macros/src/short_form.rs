//! The short form `constraint!(expr)`: one scalar expression of the standard CCZ4 fields,
//! rewritten into the full form (the fields declared, `R` and `R_ij` the Ricci scalar and
//! tensor of the metric, one output `C`) and wrapped into a block that evaluates to the
//! kernel's handle, `Kernel::of::<Constraint>()`.

use proc_macro2::{Group, Ident, Span, TokenStream, TokenTree};
use quote::quote;
use syn::{Error, Result};

use crate::pipeline;

/// Splits `crate = PATH; rest` into the path (`::gr_core` if absent) and the rest.
fn split_crate_path(input: TokenStream) -> (TokenStream, TokenStream) {
    let tokens: Vec<TokenTree> = input.into_iter().collect();
    let is_ident =
        |t: Option<&TokenTree>, s: &str| matches!(t, Some(TokenTree::Ident(i)) if i == s);
    let is_punct =
        |t: Option<&TokenTree>, c: char| matches!(t, Some(TokenTree::Punct(p)) if p.as_char() == c);
    if is_ident(tokens.first(), "crate") && is_punct(tokens.get(1), '=') {
        if let Some(end) = tokens.iter().position(|t| is_punct(Some(t), ';')) {
            let path = tokens[2..end].iter().cloned().collect();
            let rest = tokens[end + 1..].iter().cloned().collect();
            return (path, rest);
        }
    }
    (quote!(::gr_core), tokens.into_iter().collect())
}

/// `R` → `ricci_scalar(metric)` (or `ricci(metric)` before `^`, as in `R^ij`) and `R_ij` →
/// `ricci(metric)_ij`, everywhere in the expression (inside parentheses too).
fn rewrite_ricci(input: TokenStream) -> TokenStream {
    let tokens: Vec<TokenTree> = input.into_iter().collect();
    let mut out = TokenStream::new();
    for (k, t) in tokens.iter().enumerate() {
        match t {
            TokenTree::Group(g) => {
                let mut inner = Group::new(g.delimiter(), rewrite_ricci(g.stream()));
                inner.set_span(g.span());
                out.extend([TokenTree::Group(inner)]);
            }
            TokenTree::Ident(i) => {
                let s = i.to_string();
                let span = i.span();
                let raised =
                    matches!(tokens.get(k + 1), Some(TokenTree::Punct(p)) if p.as_char() == '^');
                let ricci = |name: &str| {
                    let f = Ident::new(name, span);
                    let metric = Ident::new("metric", span);
                    quote!(#f(#metric))
                };
                if s == "R" {
                    out.extend(ricci(if raised { "ricci" } else { "ricci_scalar" }));
                } else if let Some(lower) = s.strip_prefix("R_") {
                    out.extend(ricci("ricci"));
                    out.extend([TokenTree::Ident(Ident::new(&format!("_{lower}"), span))]);
                } else {
                    out.extend([t.clone()]);
                }
            }
            _ => out.extend([t.clone()]),
        }
    }
    out
}

/// The kernel of the short form and the block expression giving its handle.
pub fn generate(input: TokenStream) -> Result<TokenStream> {
    let (path, expr) = split_crate_path(input);
    if expr.is_empty() {
        return Err(Error::new(
            Span::call_site(),
            "`constraint!()` needs an expression, e.g. `constraint!(R + 2/3 K^2 - A_kl A^kl)`, \
             or the full form starting with `pub struct Name;`",
        ));
    }
    let expr = rewrite_ricci(expr);
    let full = quote! {
        crate = #path;
        /// The expression of a short-form `constraint!`.
        struct Constraint;
        order 4;
        fields {
            chi (conformal_factor), h_ij (symmetric, metric), K, A_ij (symmetric), Theta,
            Gamma^i, lapse, shift^i, B^i,
        }
        C = #expr;
    };
    let kernel = pipeline::generate(full)?;
    Ok(quote! {
        {
            #kernel
            #path::Kernel::of::<Constraint>()
        }
    })
}
