//! Index checking: free and dummy indices, ranks, positions, metrics. Runs before any
//! expansion, so that every error points at the place in the source where it was made.

use std::collections::HashMap;

use proc_macro2::Span;
use syn::{Error, Result};

use crate::ast::{show_indices, Expr, Idx, Pos};
use crate::functions::F;

/// What a name in an expression refers to, as far as index checking is concerned.
#[derive(Clone, Debug)]
pub enum SymKind {
    /// A declared field (`differentiable`: derivatives of it may be taken).
    Field { decl: Vec<Pos> },
    /// A scalar parameter or constant.
    Scalar,
    /// A scalar argument of the user function whose body is being checked.
    Arg,
    /// An intermediate or built-in tensor with declared positions.
    Tensor { decl: Vec<Pos> },
    /// The physical metric γ_ij = h_ij / χ, which is written `gamma_ij` or, for its inverse
    /// γ^ij = χ h^ij, `gamma^ij`.
    PhysicalMetric,
}

/// Checks a reference to the physical metric: two different letters, both down or both up
/// (raising one index with h, which moves indices, would not give the physical γ^i_j).
fn check_physical_metric(name: &str, idx: &[Idx], span: Span) -> Result<()> {
    match idx {
        [a, b] if a.pos == b.pos && a.letter != b.letter => Ok(()),
        [_, _] => Err(Error::new(
            span,
            format!("the physical metric is written `{name}_ij` or, for its inverse, `{name}^ij`, with two different indices (indices are moved with the conformal metric h_ij, not with `{name}`: for a mixed or traced form, contract `{name}` with another tensor explicitly)"),
        )),
        _ => Err(rank_error(name, &[Pos::Lo, Pos::Lo], idx, span)),
    }
}

/// Answers which names exist and whether a metric is declared.
pub trait Scope {
    /// The kind of a name written with the indices `idx`, or an error explaining why it is
    /// not available.
    fn lookup(&self, name: &str, idx: &[Idx], span: Span) -> Result<SymKind>;
    /// Whether a metric to raise and lower indices exists.
    fn has_metric(&self) -> bool;
    /// Declared positions of the result of a call (`ricci(..)_ij`), checking its arguments.
    fn call(&self, func: &str, args: &[Expr], span: Span) -> Result<Vec<Pos>>;
}

/// Free indices of each checked expression node, keyed by its address.
pub type FreeMap = HashMap<usize, Vec<Idx>>;

/// Key of an expression node in a [`FreeMap`].
pub fn key(e: &Expr) -> usize {
    e as *const Expr as usize
}

fn pos_name(p: Pos) -> &'static str {
    match p {
        Pos::Up => "upper",
        Pos::Lo => "lower",
    }
}

/// Combines the index lists of the factors of one product (or of one tensor reference):
/// letters written once are free, letters written twice are summed, a third use is an error.
fn combine(lists: &[&[Idx]], scope: &dyn Scope) -> Result<Vec<Idx>> {
    let mut seen: Vec<(Idx, usize)> = Vec::new();
    for l in lists {
        for i in l.iter() {
            if let Some(e) = seen.iter_mut().find(|(s, _)| s.letter == i.letter) {
                e.1 += 1;
                if e.1 == 2 && e.0.pos == i.pos && !scope.has_metric() {
                    return Err(Error::new(
                        i.span,
                        format!(
                            "index `{}` is summed over two {} positions, which needs a metric: declare one field with `(symmetric, metric)`, or write one index up and one down",
                            i.letter,
                            pos_name(i.pos)
                        ),
                    ));
                }
                if e.1 == 3 {
                    return Err(Error::new(
                        i.span,
                        format!("index `{}` is used three times in one product: rename one pair of summed indices", i.letter),
                    ));
                }
            } else {
                seen.push((*i, 1));
            }
        }
    }
    Ok(seen
        .into_iter()
        .filter(|(_, n)| *n == 1)
        .map(|(i, _)| i)
        .collect())
}

/// An error underlining the source from the token at `start` to the token at `end`.
fn error_from_to(start: Span, end: Span, msg: String) -> Error {
    let tok = |s: Span| {
        let mut p = proc_macro2::Punct::new('/', proc_macro2::Spacing::Alone);
        p.set_span(s);
        proc_macro2::TokenTree::Punct(p)
    };
    Error::new_spanned(
        proc_macro2::TokenStream::from_iter([tok(start), tok(end)]),
        msg,
    )
}

fn same_set(a: &[Idx], b: &[Idx]) -> bool {
    a.len() == b.len()
        && a.iter()
            .all(|x| b.iter().any(|y| y.letter == x.letter && y.pos == x.pos))
}

fn n_indices(n: usize) -> String {
    match n {
        0 => "no indices".to_string(),
        1 => "1 index".to_string(),
        n => format!("{n} indices"),
    }
}

fn rank_error(name: &str, decl: &[Pos], written: &[Idx], span: Span) -> Error {
    let decl_idx: Vec<Idx> = decl
        .iter()
        .zip("ijklmn".chars())
        .map(|(p, l)| Idx {
            letter: l,
            pos: *p,
            span,
        })
        .collect();
    Error::new(
        span,
        format!(
            "wrong rank: `{name}` has {} (declared `{name}{}`), but is written with {} (`{name}{}`)",
            n_indices(decl.len()),
            if decl.is_empty() { String::new() } else { show_indices(&decl_idx) },
            n_indices(written.len()),
            if written.is_empty() { String::new() } else { show_indices(written) },
        ),
    )
}

/// Checks an expression and records the free indices of every node in `free`.
pub fn check(e: &Expr, scope: &dyn Scope, free: &mut FreeMap) -> Result<Vec<Idx>> {
    let f = match e {
        Expr::Num { .. } => Vec::new(),
        Expr::Ref { name, idx } => {
            let decl = match scope.lookup(&name.to_string(), idx, name.span())? {
                SymKind::Scalar | SymKind::Arg => Vec::new(),
                SymKind::Field { decl } | SymKind::Tensor { decl } => decl,
                SymKind::PhysicalMetric => {
                    check_physical_metric(&name.to_string(), idx, name.span())?;
                    vec![Pos::Lo, Pos::Lo]
                }
            };
            if decl.len() != idx.len() {
                return Err(rank_error(&name.to_string(), &decl, idx, name.span()));
            }
            if !scope.has_metric() {
                if let Some((i, _)) = idx.iter().zip(&decl).find(|(i, d)| i.pos != **d) {
                    return Err(Error::new(
                        i.span,
                        format!("index `{}` of `{name}` is written {} but declared {}: moving it needs a metric (declare one field with `(symmetric, metric)`)", i.letter, pos_name(i.pos), pos_name(if i.pos == Pos::Up { Pos::Lo } else { Pos::Up })),
                    ));
                }
            }
            combine(&[idx], scope)?
        }
        Expr::Deriv { axes, target, span } => {
            if axes.len() > 2 {
                return Err(Error::new(
                    *span,
                    format!("derivative of order {}: only first and second derivatives `d_i X`, `d_i d_j X` are supported", axes.len()),
                ));
            }
            let idx = check_field_operand(&DERIVATIVE, target, *span, scope, free)?;
            let mut all = idx.clone();
            all.extend(axes.iter().copied());
            combine(&[&all], scope)?
        }
        Expr::Advec {
            vector,
            target,
            span,
        } => {
            let v = vector.to_string();
            let is_vector = matches!(
                scope.lookup(&v, &[], vector.span()),
                Ok(SymKind::Field { decl }) if decl == [Pos::Up]
            );
            if !is_vector {
                return Err(Error::new(
                    vector.span(),
                    format!("advection by `{v}`, which is not a vector field: `advec(v) X` = v^k d_k X takes a field declared with one upper index, e.g. `shift^i`"),
                ));
            }
            check_field_operand(&ADVECTION, target, *span, scope, free)?
        }
        Expr::Call { func, args, idx }
            if idx.is_empty()
                && args.len() == 1
                && F::named(&func.to_string())
                    .is_some_and(|f| f.spec().callable && f.spec().componentwise) =>
        {
            // A function that acts on each component (`abs`): its free indices are those of
            // its argument.
            check(&args[0], scope, free)?
        }
        Expr::Call { func, args, idx } if func == "diff" => {
            check_diff(func, args, idx, scope, free)?
        }
        Expr::Call { func, args, idx } => {
            let decl = scope.call(&func.to_string(), args, func.span())?;
            for a in args {
                // Built-ins that take a field name check their argument themselves.
                if matches!(func.to_string().as_str(), "ricci" | "ricci_scalar") {
                    continue;
                }
                let fa = check(a, scope, free)?;
                if !fa.is_empty() {
                    return Err(Error::new(
                        a.span(),
                        format!("the argument of `{func}` must be a scalar, but it has free indices `{}`", show_indices(&fa)),
                    ));
                }
            }
            if decl.len() != idx.len() {
                return Err(rank_error(&func.to_string(), &decl, idx, func.span()));
            }
            combine(&[idx], scope)?
        }
        Expr::Neg(a, _) => check(a, scope, free)?,
        Expr::Add(a, b, _) => {
            let fa = check(a, scope, free)?;
            let fb = check(b, scope, free)?;
            if !same_set(&fa, &fb) {
                return Err(Error::new(
                    b.span(),
                    format!(
                        "unbalanced free indices: this term has free indices `{}`, but the terms before it have `{}`",
                        show_indices(&fb),
                        show_indices(&fa)
                    ),
                ));
            }
            fa
        }
        Expr::Mul(..) => {
            let mut factors = Vec::new();
            flatten_mul(e, &mut factors);
            let mut lists = Vec::new();
            for f in &factors {
                lists.push(check(f, scope, free)?);
            }
            // Record the free indices of the nested binary products too.
            let refs: Vec<&[Idx]> = lists.iter().map(|l| l.as_slice()).collect();
            let result = combine(&refs, scope)?;
            record_products(e, scope, free)?;
            result
        }
        Expr::Div(a, b, span) => {
            let fa = check(a, scope, free)?;
            let fb = check(b, scope, free)?;
            if !fb.is_empty() {
                return Err(error_from_to(
                    *span,
                    b.span(),
                    format!("division by a tensor: the divisor has free indices `{}`; only scalars can divide", show_indices(&fb)),
                ));
            }
            fa
        }
        Expr::Pow(a, _, span) => {
            let fa = check(a, scope, free)?;
            if !fa.is_empty() {
                return Err(Error::new(
                    *span,
                    format!("power of a tensor: the base has free indices `{}`; write the contraction out, e.g. `A_ij A^ij`", show_indices(&fa)),
                ));
            }
            fa
        }
    };
    free.insert(key(e), f.clone());
    Ok(f)
}

/// How the errors of [`check_field_operand`] name an operator.
struct Operator {
    /// `derivative`.
    what: &'static str,
    /// How it is written, `` `d_i` ``.
    op: &'static str,
    /// What to take instead, `derivatives of the fields`.
    of_fields: &'static str,
    /// What happens to the operand, `differentiated`.
    done: &'static str,
}

const DERIVATIVE: Operator = Operator {
    what: "derivative",
    op: "`d_i`",
    of_fields: "derivatives of the fields",
    done: "differentiated",
};

const ADVECTION: Operator = Operator {
    what: "advection",
    op: "`advec(v)`",
    of_fields: "the advection of the fields",
    done: "advected",
};

/// Checks the operand of a stencil operator (`d_i X`, `advec(v) X`): a declared field written
/// with its declared index positions and no trace. Returns its indices.
fn check_field_operand(
    o: &Operator,
    target: &Expr,
    span: Span,
    scope: &dyn Scope,
    free: &mut FreeMap,
) -> Result<Vec<Idx>> {
    let Expr::Ref { name, idx } = target else {
        return Err(Error::new(
            span,
            format!("{} of an expression that is not a field: {} applies only to a field declared in `fields {{ ... }}` (take {} and combine them)", o.what, o.op, o.of_fields),
        ));
    };
    let decl = match scope.lookup(&name.to_string(), idx, name.span())? {
        SymKind::Field { decl } => decl,
        kind => {
            let kind = match kind {
                SymKind::Scalar => "a parameter or constant",
                SymKind::Arg => "a function argument",
                _ => "an intermediate (`let`) or built-in",
            };
            return Err(Error::new(
                name.span(),
                format!("{} of an expression that is not a field: `{name}` is {kind}, not a field declared in `fields {{ ... }}`, and only fields can be {} (write the {} out in terms of {})", o.what, o.done, o.what, o.of_fields.replace("the fields", "fields")),
            ));
        }
    };
    if decl.len() != idx.len() {
        return Err(rank_error(&name.to_string(), &decl, idx, name.span()));
    }
    if let Some((i, _)) = idx.iter().zip(&decl).find(|(i, d)| i.pos != **d) {
        return Err(Error::new(
            i.span,
            format!("inside a {}, `{name}` must be written with its declared index positions (index `{}` is declared {}): raise or lower outside the {}", o.what, i.letter, pos_name(if i.pos == Pos::Up { Pos::Lo } else { Pos::Up }), o.what),
        ));
    }
    let inner = combine(&[idx], scope)?;
    if inner.len() != idx.len() {
        return Err(Error::new(
            name.span(),
            format!(
                "a trace inside a {} is not supported: contract outside the {}",
                o.what, o.what
            ),
        ));
    }
    free.insert(key(target), inner);
    Ok(idx.clone())
}

/// Checks `diff(expr, x)`: `x` must be a scalar name; the result has the free indices of
/// `expr`.
fn check_diff(
    func: &proc_macro2::Ident,
    args: &[Expr],
    idx: &[Idx],
    scope: &dyn Scope,
    free: &mut FreeMap,
) -> Result<Vec<Idx>> {
    let [e, var] = args else {
        return Err(Error::new(
            func.span(),
            format!(
                "`diff` takes 2 arguments, `diff(expression, variable)`, got {}",
                args.len()
            ),
        ));
    };
    if let Some(i) = idx.first() {
        return Err(Error::new(
            i.span,
            "`diff(..)` takes no indices: its result has the free indices of the expression it differentiates",
        ));
    }
    let Expr::Ref { name, idx: vidx } = var else {
        return Err(Error::new(
            var.span(),
            "the variable of `diff` must be a name: a scalar field, parameter, intermediate (`let`) or function argument",
        ));
    };
    let kind = scope.lookup(&name.to_string(), vidx, name.span())?;
    let tensor = match &kind {
        SymKind::Field { decl } | SymKind::Tensor { decl } => !decl.is_empty() || !vidx.is_empty(),
        SymKind::PhysicalMetric => true,
        SymKind::Scalar | SymKind::Arg => false,
    };
    if tensor {
        return Err(Error::new(
            name.span(),
            format!("`diff` differentiates with respect to a scalar, but `{name}` is a tensor: differentiate with respect to a scalar intermediate (`let x = ...;`) instead"),
        ));
    }
    if !vidx.is_empty() {
        return Err(rank_error(&name.to_string(), &[], vidx, name.span()));
    }
    check(var, scope, free)?;
    check(e, scope, free)
}

/// The factors of a chain of products `a b c ...` (divisions and other nodes end a chain).
pub fn flatten_mul<'a>(e: &'a Expr, out: &mut Vec<&'a Expr>) {
    if let Expr::Mul(a, b) = e {
        flatten_mul(a, out);
        flatten_mul(b, out);
    } else {
        out.push(e);
    }
}

fn record_products(e: &Expr, scope: &dyn Scope, free: &mut FreeMap) -> Result<Vec<Idx>> {
    if let Expr::Mul(a, b) = e {
        let fa = record_products(a, scope, free)?;
        let fb = record_products(b, scope, free)?;
        let r = combine(&[&fa, &fb], scope)?;
        free.insert(key(e), r.clone());
        Ok(r)
    } else {
        Ok(free[&key(e)].clone())
    }
}

/// Checks that the free indices of a right-hand side match its left-hand side.
pub fn check_lhs(lhs_name: &str, lhs: &[Idx], rhs_free: &[Idx], rhs_span: Span) -> Result<()> {
    for (n, i) in lhs.iter().enumerate() {
        if lhs[..n].iter().any(|j| j.letter == i.letter) {
            return Err(Error::new(
                i.span,
                format!(
                    "index `{}` appears twice on the left-hand side of `{lhs_name}`",
                    i.letter
                ),
            ));
        }
    }
    if !same_set(lhs, rhs_free) {
        return Err(Error::new(
            rhs_span,
            format!(
                "unbalanced free indices: the right-hand side has free indices `{}`, but the left-hand side `{lhs_name}` has `{}`",
                show_indices(rhs_free),
                show_indices(lhs)
            ),
        ));
    }
    Ok(())
}
