//! `gr-macros`: the Einstein-notation DSL of the `gr` toolkit.
//!
//! [`constraint!`] takes tensor equations in index notation, checks their indices at compile
//! time, expands them into a CSE'd scalar DAG and emits a type implementing
//! `gr_core::PointKernel`: the pointwise forward function, its reverse-mode adjoint (by source
//! transformation of the DAG), and metadata telling the executors which derivatives to
//! compute with which stencil.
//!
//! ```text
//! constraint! {
//!     /// The CCZ4 Hamiltonian and momentum constraints.
//!     pub struct Constraints;
//!     order 4;
//!     fields {
//!         chi (conformal_factor), h_ij (symmetric, metric), K, A_ij (symmetric), Gamma^i,
//!     }
//!     params { Lambda }
//!     Ham = ricci_scalar(metric) + 2/3 K^2 - A_kl A^kl - 2 Lambda;
//!     Mom_i = h^jk (d_k A_ij - chris^l_ki A_lj - chris^l_kj A_il)
//!             - 3/2 h^jk A_ij d_k chi / chi - 2/3 d_i K;
//! }
//! ```
//!
//! # Grammar
//! - `pub struct Name;` names the generated type (doc comments are kept).
//! - `order 4;` or `order 6;` selects the centred stencils (default 4).
//! - `fields { ... }` declares the inputs, in order: `chi`, `Gamma^i`, `S_i`, `h_ij`,
//!   `T^ij`, ... with optional attributes `(symmetric)` (a rank-2 field stored as the 6
//!   components 11, 12, 13, 22, 23, 33), `(metric)` (the symmetric field that raises and
//!   lowers indices; its inverse is computed once per point) and `(conformal_factor)` (the χ of
//!   γ_ij = h_ij / χ). Component names: `chi`, `Gamma1..3`, `h11, h12, ...`.
//! - `params { a, b }` declares run-time scalar parameters.
//! - `let name^k_ij = expr;` defines an intermediate; `Out_i = expr;` defines an output
//!   (components `Out1..3`). All outputs of a kernel share their intermediates.
//! - Expressions: numbers (`2/3` is a rational constant), sums, products by juxtaposition or
//!   `*`, division by scalars, integer powers `K^2`, parentheses, `sqrt`, `exp`, `ln`, `abs`
//!   (of each component of a tensor),
//!   `max(a, b)`, `min(a, b)`, the constant `pi`; Einstein summation over an index written
//!   twice (one up and one down, or, with a metric, twice at the same height); indices written
//!   at another height than declared are moved with the metric.
//! - Derivatives of fields: `d_i X`, `d_i d_j X` (4th- or 6th-order centred stencils).
//! - Built-ins (need the metric, and for Ricci the conformal factor): `chris_kij` = Γ̃_kij
//!   (so `chris^k_ij` = Γ̃^k_ij), `chris_contracted^k` = Γ̃^k, `ricci(G)_ij` and
//!   `ricci_scalar(G)` where `G` says which Γ^i the Ricci tensor uses: the name of an evolved
//!   vector field (`ricci(Gamma)_ij`, GRChombo `compute_ricci_Z` with Z = 0) or `metric` (the
//!   Γ̃^i computed from the metric, GRChombo `compute_ricci`).
//! - Index letters are `i j k l m n p q r s`.
//! - User functions: `fn name(a, b) = expr;` defines a scalar function of scalar arguments
//!   (names without indices). Its body may use its arguments, the parameters, `pi`, the
//!   built-in functions and the functions defined before it (no fields, intermediates or
//!   built-in tensors: pass them as arguments; no recursion). A call `name(x, y)` takes scalar
//!   expressions and is inlined where it is written, so CSE shares it and its adjoint comes
//!   from the DAG like everything else. User functions cannot take the names of the built-in
//!   functions.
//! - Differentiation: `diff(expr, x)` is the partial derivative of `expr` with respect to the
//!   scalar `x`, a scalar field, parameter, scalar intermediate (`let`) or argument of the
//!   enclosing function. It is taken at expansion, by forward mode over the DAG of `expr`
//!   (structural: the rules of `+ − · /`, powers, `sqrt`, `exp`, `ln`, with the adjoint's
//!   subgradients for `abs`, `max`, `min`, and no simplifier beyond constant folding and CSE).
//!   Only the occurrences of `x` written in `expr` (and, for a field or parameter, in the
//!   bodies of the functions `expr` calls) vary: every other name is held fixed, also an
//!   intermediate computed from `x`, a derivative `d_i x` and the built-ins. So `fn G2(phi,
//!   X) = g2 X^2;` and `diff(G2(phi, X), X)` give `2 g2 X`, `diff(diff(G2(phi, X), X), X)`
//!   gives `2 g2`, and `fn dV(phi) = diff(V(phi), phi);` is the derivative of a potential.
//!   `expr` may be a tensor: the result has its free indices.
//!
//! Set `GR_KERNEL_DUMP_DIR=DIR` while compiling to write the generated code of every kernel
//! to `DIR/<Name>.rs`.

use proc_macro::TokenStream;

mod adjoint;
mod ast;
mod check;
mod dag;
mod emit;
mod emit_wgsl;
mod expand;
mod geometry;
mod kernel;
mod parse;

/// Compiles tensor equations in Einstein notation into a `gr_core::PointKernel`: see the
/// crate documentation for the grammar.
#[proc_macro]
pub fn constraint(input: TokenStream) -> TokenStream {
    match kernel::generate(input.into()) {
        Ok(ts) => ts.into(),
        Err(e) => e.to_compile_error().into(),
    }
}
