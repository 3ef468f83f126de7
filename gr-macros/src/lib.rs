//! `gr-macros`: the Einstein-notation DSL of the `gr` toolkit.
//!
//! [`constraint!`] takes tensor equations in index notation, checks their indices at compile
//! time, expands them into a CSE'd scalar DAG and emits a type implementing
//! `gr_core::PointKernel`: the pointwise forward function, its reverse-mode adjoint (by source
//! transformation of the DAG), and metadata telling the executors which derivatives to
//! compute with which stencil.
//!
//! Invoke it as `gr_core::constraint!` (or `gr::constraint!`): that wrapper passes its own
//! crate path to this macro as the hidden first item `crate = $crate;`, so the generated code
//! names `gr_core` through it and compiles in a crate that depends on `gr` alone. Without
//! that item the generated code names `::gr_core`.
//!
//! # Pipeline
//! 1. parse ([`parse`] into the syntax tree of [`ast`]);
//! 2. check ([`check`]: indices, ranks, positions, names; run on each statement just before
//!    it is expanded, so that every error points at the token that caused it);
//! 3. expand ([`expand`]: every component into the hash-consed scalar DAG of [`dag`], with
//!    the built-in tensors of [`geometry`] and the built-in functions of [`functions`]);
//! 4. adjoint ([`adjoint`]: reverse mode by source transformation, into the same DAG);
//! 5. emit ([`emit`]: one schedule of the DAG, written as Rust tokens by [`emit::rust`] and
//!    as WGSL text by [`emit::wgsl`]).
//!
//! [`pipeline`] runs them in order; its front end (stages 1–3) is also what the fuzz driver in
//! `fuzz/` runs.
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
//!   components 11, 12, 13, 22, 23, 33; every rank-2 field is declared symmetric), `(metric)`
//!   (the symmetric field that raises and lowers indices; its inverse is computed once per
//!   point) and `(conformal_factor)` (the χ of γ_ij = h_ij / χ); at most one field of each
//!   role. Component names: `chi`, `Gamma1..3`, `h11, h12, ...`.
//! - `params { a, b = 1, c = -2/3 }` declares run-time scalar parameters with their defaults
//!   (`KernelInfo::param_defaults`; 0 where none is given). A parameter's name cannot end in
//!   `_` and index letters (`eps_r` would read as `eps` with the index `r`).
//! - `let name^k_ij = expr;` defines an intermediate; `Out_i = expr;` defines an output
//!   (components `Out1..3`). All outputs of a kernel share their intermediates.
//! - Expressions: numbers (`2/3` is a rational constant), sums, products by juxtaposition or
//!   `*`, division by scalars, integer powers `K^2`, parentheses, the built-in functions
//!   `sqrt`, `exp`, `ln`, `pow(a, b)` (a real power, `f64::powf`), `tanh`, `abs` (of each
//!   component of a tensor), `max(a, b)`, `min(a, b)` (the table of [`functions`]), the
//!   constant `pi`; Einstein summation over an
//!   index written twice (one up and one down, or, with a metric, twice at the same height);
//!   indices written at another height than declared are moved with the metric. The metric
//!   that moves indices is the declared `(metric)` field, in a conformal decomposition the
//!   conformal h_ij, not the physical γ_ij. Constants are folded at compile time, and one that
//!   is not finite (`1/0`, `ln(0)`, `exp(1000)`) is an error.
//! - Derivatives of fields: `d_i X`, `d_i d_j X` (4th- or 6th-order centred stencils).
//! - Evolution equations: `dt X = expr;` defines the time derivative of the field `X`,
//!   written with its declared indices (`dt h_ij`, `dt Gamma^i`): its outputs are named like
//!   the field's stored components (`h11, h12, ...`: 6 for a symmetric field). A kernel may mix
//!   them with ordinary outputs.
//! - Advection: `advec(v) X` = v^k ∂_k X for a vector field `v^i` and a field `X`, with
//!   GRTeclyn's 4th-order one-sided stencils (`FourthOrderDerivatives::advection_term`):
//!   along each axis the one biased to +k where v^k > 0, else the one biased to −k. Both are
//!   computed and the product with v^k selects one (exactly); the choice has zero derivative,
//!   and at v^k = 0 the second is chosen (so is its cotangent).
//! - Dissipation: the statement `dissipation(sigma);` (a parameter) adds σ times GRTeclyn's
//!   Kreiss–Oliger operator (`add_dissipation`, 7 points per axis, summed over the axes) to
//!   every `dt` output; `dissipation(sigma) except Theta, B;` leaves those fields' out.
//! - Ghosts: centred stencils need the order's ghost points (2 or 3); the one-sided and
//!   dissipation stencils need 3 (`KernelInfo::ghost`), and the executors check the boxes have
//!   them.
//! - Built-ins (need the metric, and for Ricci the conformal factor): `chris_kij` = Γ̃_kij
//!   (so `chris^k_ij` = Γ̃^k_ij), `chris_contracted^k` = Γ̃^k, `ricci(G)_ij` and
//!   `ricci_scalar(G)` where `G` says which Γ^i the Ricci tensor uses: the name of an evolved
//!   vector field (`ricci(Gamma)_ij`, GRChombo `compute_ricci_Z` with Z = 0) or `metric` (the
//!   Γ̃^i computed from the metric, GRChombo `compute_ricci`). With the conformal factor also
//!   the physical metric `gamma_ij` = h_ij / χ and its inverse `gamma^ij` = χ h^ij (written
//!   with both indices down or both up: the other heights would be moved with h).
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
//! to `DIR/<Name>.rs` (as one line of tokens: `rustfmt` lays it out). The generated code reads
//! the variable with `option_env!`, so cargo rebuilds the crates that invoke the macro when it
//! is set, changed or unset.

use proc_macro::TokenStream;

pub(crate) mod adjoint;
pub(crate) mod ast;
pub(crate) mod check;
pub(crate) mod dag;
pub(crate) mod emit;
pub(crate) mod expand;
pub(crate) mod functions;
pub(crate) mod geometry;
pub(crate) mod parse;
pub(crate) mod pipeline;
pub(crate) mod short_form;
#[cfg(test)]
mod tests;

/// Compiles tensor equations in Einstein notation into a `gr_core::PointKernel`: see the
/// crate documentation for the grammar. Invoke it through `gr_core::constraint!`.
#[proc_macro]
pub fn constraint(input: TokenStream) -> TokenStream {
    match pipeline::generate(input.into()) {
        Ok(ts) => ts.into(),
        Err(e) => e.to_compile_error().into(),
    }
}

/// The short form of `constraint!`: one scalar expression of the standard CCZ4 fields, to a
/// block that evaluates to its kernel handle. Invoke it through `gr_core::constraint!(expr)`.
#[doc(hidden)]
#[proc_macro]
pub fn constraint_expr(input: TokenStream) -> TokenStream {
    match short_form::generate(input.into()) {
        Ok(ts) => ts.into(),
        Err(e) => e.to_compile_error().into(),
    }
}
