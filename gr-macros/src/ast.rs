//! The syntax tree of a `constraint!` invocation.

use proc_macro2::{Ident, Span, TokenStream};

/// Position of a tensor index.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Pos {
    /// Contravariant, written `^i`.
    Up,
    /// Covariant, written `_i`.
    Lo,
}

impl Pos {
    /// The marker the DSL writes for this position.
    pub fn mark(self) -> char {
        match self {
            Pos::Up => '^',
            Pos::Lo => '_',
        }
    }
}

/// One index of a tensor reference, e.g. the `k` of `chris^k_ij`.
#[derive(Clone, Copy, Debug)]
pub struct Idx {
    /// The index letter.
    pub letter: char,
    /// Up or down.
    pub pos: Pos,
    /// Where it was written.
    pub span: Span,
}

/// Writes indices the way the DSL spells them, e.g. `^k_ij`.
pub fn show_indices(idx: &[Idx]) -> String {
    let mut s = String::new();
    let mut last = None;
    for i in idx {
        if last != Some(i.pos) {
            s.push(i.pos.mark());
            last = Some(i.pos);
        }
        s.push(i.letter);
    }
    if s.is_empty() {
        s.push_str("(none)");
    }
    s
}

/// An expression of the DSL.
#[derive(Clone, Debug)]
pub enum Expr {
    /// A numeric literal.
    Num { value: f64, span: Span },
    /// A field, parameter, intermediate, built-in or constant, with its indices.
    Ref { name: Ident, idx: Vec<Idx> },
    /// Partial derivatives `d_i d_j X` of a field reference.
    Deriv {
        axes: Vec<Idx>,
        target: Box<Expr>,
        span: Span,
    },
    /// The advection derivative `advec(v) X` = v^k ∂_k X of a field, with one-sided
    /// stencils chosen by the sign of each v^k.
    Advec {
        /// The vector field that advects.
        vector: Ident,
        /// The field advected (a field reference).
        target: Box<Expr>,
        span: Span,
    },
    /// A function or built-in call, e.g. `sqrt(x)`, `ricci(Gamma)_ij`.
    Call {
        func: Ident,
        args: Vec<Expr>,
        idx: Vec<Idx>,
    },
    /// Negation.
    Neg(Box<Expr>, Span),
    /// Sum or difference.
    Add(Box<Expr>, Box<Expr>, bool),
    /// Product.
    Mul(Box<Expr>, Box<Expr>),
    /// Quotient (the divisor must be a scalar).
    Div(Box<Expr>, Box<Expr>, Span),
    /// Integer power (the base must be a scalar).
    Pow(Box<Expr>, i32, Span),
}

impl Expr {
    /// A span to point at for errors about this expression (its first token).
    pub fn span(&self) -> Span {
        match self {
            Expr::Num { span, .. }
            | Expr::Deriv { span, .. }
            | Expr::Advec { span, .. }
            | Expr::Neg(_, span) => *span,
            Expr::Ref { name, .. } | Expr::Call { func: name, .. } => name.span(),
            Expr::Add(a, _, _) | Expr::Mul(a, _) | Expr::Div(a, _, _) | Expr::Pow(a, _, _) => {
                a.span()
            }
        }
    }

    /// The token that computes this expression's value: the operator of a quotient or a
    /// power, else [`Expr::span`].
    pub fn op_span(&self) -> Span {
        match self {
            Expr::Div(_, _, span) | Expr::Pow(_, _, span) => *span,
            e => e.span(),
        }
    }
}

/// Attributes of a declared field.
#[derive(Clone, Debug, Default)]
pub struct FieldAttrs {
    /// A rank-2 field stored as its 6 independent components.
    pub symmetric: bool,
    /// The metric that raises and lowers indices.
    pub metric: bool,
    /// The conformal factor χ of the conformal decomposition γ_ij = h_ij / χ.
    pub conformal_factor: bool,
}

/// A declared field.
#[derive(Clone, Debug)]
pub struct FieldDecl {
    /// Its name (the stem of its component names).
    pub name: Ident,
    /// Its declared index positions (letters are placeholders).
    pub idx: Vec<Idx>,
    /// Its attributes.
    pub attrs: FieldAttrs,
}

/// What the left-hand side of an equation defines.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Target {
    /// An intermediate, `let name = ...;` (not an output).
    Let,
    /// An output, `Name = ...;`.
    Output,
    /// The time derivative of an evolved field, `dt X = ...;`: outputs named like the
    /// field's components, with the kernel's dissipation added.
    Evolution,
}

/// An intermediate (`let`), an output or an evolution equation (`dt`).
#[derive(Clone, Debug)]
pub struct Assign {
    /// Name on the left-hand side (the field's, for `dt`).
    pub name: Ident,
    /// Free indices on the left-hand side.
    pub idx: Vec<Idx>,
    /// The right-hand side.
    pub rhs: Expr,
    /// What the equation defines.
    pub target: Target,
}

/// `dissipation(sigma) except X, Y;`: Kreiss–Oliger dissipation, `sigma` times GRTeclyn's
/// 7-point operator summed over the axes, added to every `dt` output but those of the
/// fields listed after `except`.
#[derive(Clone, Debug)]
pub struct Dissipation {
    /// The parameter that scales it.
    pub sigma: Ident,
    /// Fields whose `dt` outputs get none.
    pub except: Vec<Ident>,
    /// The `dissipation` keyword.
    pub span: Span,
}

/// A user function `fn name(a, b) = expr;`: a scalar expression of its scalar arguments (and
/// of the parameters and constants), inlined at every call.
#[derive(Clone, Debug)]
pub struct FnDef {
    /// Its name.
    pub name: Ident,
    /// Its arguments, in call order.
    pub args: Vec<Ident>,
    /// The body.
    pub body: Expr,
}

/// One statement of a kernel, in source order.
#[derive(Clone, Debug)]
pub enum Stmt {
    /// An intermediate (`let`) or an output.
    Assign(Assign),
    /// A user function.
    Fn(FnDef),
    /// The dissipation of the `dt` outputs.
    Dissipation(Dissipation),
}

/// A run-time parameter.
#[derive(Clone, Debug)]
pub struct Param {
    /// Its name.
    pub name: Ident,
    /// Its default value (`params { G = 1 }`; 0 where none is given).
    pub default: f64,
}

/// A whole kernel definition.
pub struct KernelDef {
    /// The path of `gr_core` in the generated code (`crate = PATH;`, default `::gr_core`).
    pub krate: TokenStream,
    /// Attributes (doc comments) and visibility of the generated type.
    pub attrs: Vec<TokenStream>,
    /// Visibility tokens.
    pub vis: TokenStream,
    /// Name of the generated type.
    pub name: Ident,
    /// Stencil order, 4 or 6.
    pub order: u8,
    /// Declared fields, in input order.
    pub fields: Vec<FieldDecl>,
    /// Run-time scalar parameters.
    pub params: Vec<Param>,
    /// Statements in order.
    pub stmts: Vec<Stmt>,
}
