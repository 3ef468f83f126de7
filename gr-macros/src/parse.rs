//! Parsing the token stream of a `constraint!` invocation into the syntax tree.
//!
//! Rust's tokenizer shapes the grammar: `A_ij` is one identifier (name `A`, lower indices
//! `ij`), `A^ij` is `A`, `^`, `ij`, `chris^k_ij` is `chris`, `^`, `k_ij`, and `2/3 K^2` is a
//! product by juxtaposition of the rational `2/3` and the power `K^2`.

use proc_macro2::{Delimiter, Ident, Span, TokenStream, TokenTree};
use quote::{quote, ToTokens};
use syn::{Error, Result};

use crate::ast::{
    Assign, Dissipation, Expr, FieldAttrs, FieldDecl, FnDef, Idx, KernelDef, Param, Pos, Stmt,
    Target,
};

/// The letters that can be tensor indices.
pub const INDEX_LETTERS: &str = "ijklmnpqrs";

fn is_index_letter(c: char) -> bool {
    INDEX_LETTERS.contains(c)
}

/// Splits `A_ij` into (`A`, lower indices `ij`); a name without an index suffix is returned
/// whole. The suffix counts as indices only when every character of it is an index letter.
pub fn split_lower(s: &str) -> (&str, &str) {
    if let Some(p) = s.rfind('_') {
        let suffix = &s[p + 1..];
        if !suffix.is_empty() && suffix.chars().all(is_index_letter) {
            return (&s[..p], suffix);
        }
    }
    (s, "")
}

/// The tokens of `ts`, with the invisible groups that `macro_rules!` wraps its fragments in
/// (a `$z:literal` passed on) replaced by their contents.
fn flatten_invisible(ts: TokenStream, out: &mut Vec<TokenTree>) {
    for t in ts {
        match t {
            TokenTree::Group(g) if g.delimiter() == Delimiter::None => {
                flatten_invisible(g.stream(), out);
            }
            t => out.push(t),
        }
    }
}

struct Cursor {
    toks: Vec<TokenTree>,
    pos: usize,
    end_span: Span,
}

impl Cursor {
    fn new(ts: TokenStream, end_span: Span) -> Self {
        let mut toks = Vec::new();
        flatten_invisible(ts, &mut toks);
        Cursor {
            toks,
            pos: 0,
            end_span,
        }
    }
    fn peek(&self) -> Option<&TokenTree> {
        self.toks.get(self.pos)
    }
    fn peek2(&self) -> Option<&TokenTree> {
        self.toks.get(self.pos + 1)
    }
    fn next(&mut self) -> Option<TokenTree> {
        let t = self.toks.get(self.pos).cloned();
        self.pos += 1;
        t
    }
    fn at_end(&self) -> bool {
        self.pos >= self.toks.len()
    }
    fn span(&self) -> Span {
        self.peek().map_or(self.end_span, TokenTree::span)
    }
    fn is_punct(&self, c: char) -> bool {
        matches!(self.peek(), Some(TokenTree::Punct(p)) if p.as_char() == c)
    }
    fn eat_punct(&mut self, c: char) -> bool {
        if self.is_punct(c) {
            self.pos += 1;
            true
        } else {
            false
        }
    }
    fn expect_punct(&mut self, c: char, what: &str) -> Result<()> {
        if self.eat_punct(c) {
            Ok(())
        } else {
            Err(Error::new(self.span(), format!("expected `{c}` {what}")))
        }
    }
    fn is_ident(&self, s: &str) -> bool {
        matches!(self.peek(), Some(TokenTree::Ident(i)) if i == s)
    }
    fn ident(&mut self, what: &str) -> Result<Ident> {
        match self.next() {
            Some(TokenTree::Ident(i)) => Ok(i),
            Some(t) => Err(Error::new(t.span(), format!("expected {what}"))),
            None => Err(Error::new(self.end_span, format!("expected {what}"))),
        }
    }
    fn group(&mut self, delim: Delimiter, what: &str) -> Result<(TokenStream, Span)> {
        match self.next() {
            Some(TokenTree::Group(g)) if g.delimiter() == delim => Ok((g.stream(), g.span_close())),
            Some(t) => Err(Error::new(t.span(), format!("expected {what}"))),
            None => Err(Error::new(self.end_span, format!("expected {what}"))),
        }
    }
}

/// Parses a whole kernel definition.
pub fn parse_kernel(ts: TokenStream) -> Result<KernelDef> {
    let mut c = Cursor::new(ts, Span::call_site());
    let krate = parse_crate_path(&mut c)?;
    let mut attrs = Vec::new();
    while c.is_punct('#') {
        let hash = c.next().unwrap();
        let (inner, _) = c.group(Delimiter::Bracket, "`[...]` after `#`")?;
        let mut t = hash.into_token_stream();
        t.extend(std::iter::once(TokenTree::Group(proc_macro2::Group::new(
            Delimiter::Bracket,
            inner,
        ))));
        attrs.push(t);
    }
    let mut vis = TokenStream::new();
    if c.is_ident("pub") {
        vis.extend(std::iter::once(c.next().unwrap()));
        if let Some(TokenTree::Group(g)) = c.peek() {
            if g.delimiter() == Delimiter::Parenthesis {
                vis.extend(std::iter::once(c.next().unwrap()));
            }
        }
    }
    if !c.is_ident("struct") {
        return Err(Error::new(
            c.span(),
            "a kernel starts with `pub struct Name;` naming the type to generate",
        ));
    }
    c.next();
    let name = c.ident("the kernel's type name")?;
    c.expect_punct(';', "after the kernel name")?;

    let mut def = KernelDef {
        krate,
        attrs,
        vis,
        name,
        order: 4,
        fields: Vec::new(),
        params: Vec::new(),
        stmts: Vec::new(),
    };
    let mut saw_fields = false;
    while !c.at_end() {
        if c.is_ident("order") {
            c.next();
            let span = c.span();
            match c.next() {
                Some(TokenTree::Literal(l)) if l.to_string() == "4" || l.to_string() == "6" => {
                    def.order = l.to_string().parse().unwrap();
                }
                _ => {
                    return Err(Error::new(
                        span,
                        "the stencil order is `order 4;` or `order 6;`",
                    ))
                }
            }
            c.expect_punct(';', "after `order N`")?;
        } else if c.is_ident("fields") {
            let kw = c.next().unwrap();
            let (body, end) = c.group(Delimiter::Brace, "`{ ... }` after `fields`")?;
            def.fields = parse_fields(body, end)?;
            if def.fields.is_empty() {
                return Err(Error::new(kw.span(), "a kernel needs at least one field"));
            }
            saw_fields = true;
        } else if c.is_ident("params") {
            c.next();
            let (body, end) = c.group(Delimiter::Brace, "`{ ... }` after `params`")?;
            let mut p = Cursor::new(body, end);
            while !p.at_end() {
                def.params.push(parse_param(&mut p)?);
                if !p.at_end() {
                    p.expect_punct(',', "between parameters")?;
                }
            }
        } else {
            def.stmts.push(parse_stmt(&mut c)?);
        }
    }
    if !saw_fields {
        return Err(Error::new(
            Span::call_site(),
            "missing `fields { ... }` declaration",
        ));
    }
    Ok(def)
}

/// The hidden first item `crate = PATH;` (the path of `gr_core` the generated code names,
/// given by the `constraint!` wrappers as `$crate`), else `::gr_core`.
fn parse_crate_path(c: &mut Cursor) -> Result<TokenStream> {
    if !(c.is_ident("crate")
        && matches!(c.peek2(), Some(TokenTree::Punct(p)) if p.as_char() == '='))
    {
        return Ok(quote!(::gr_core));
    }
    c.pos += 2;
    let mut path = TokenStream::new();
    while !c.at_end() && !c.is_punct(';') {
        path.extend(c.next());
    }
    if path.is_empty() {
        return Err(Error::new(
            c.span(),
            "expected the path of `gr_core` after `crate =`",
        ));
    }
    c.expect_punct(';', "after `crate = PATH`")?;
    Ok(path)
}

/// Parses `name` or `name = default` in `params { ... }`; the default is a number, possibly
/// negative or a quotient, e.g. `-1/3`.
fn parse_param(c: &mut Cursor) -> Result<Param> {
    let name = c.ident("a parameter name")?;
    let s = name.to_string();
    let (stem, suffix) = split_lower(&s);
    if !suffix.is_empty() {
        return Err(Error::new(
            name.span(),
            format!("the parameter name `{s}` reads as `{stem}` with the lower indices `{suffix}` (`_` followed by index letters, {INDEX_LETTERS}, writes indices): choose another name, e.g. `{stem}{suffix}`"),
        ));
    }
    if !c.eat_punct('=') {
        return Ok(Param { name, default: 0.0 });
    }
    let span = c.span();
    let neg = c.eat_punct('-');
    let number = |c: &mut Cursor| match c.next() {
        Some(TokenTree::Literal(l)) => parse_number(&l),
        t => Err(Error::new(
            t.map_or(c.end_span, |t| t.span()),
            format!("the default of `{name}` is a number, e.g. `{name} = 1`, `{name} = -2/3`"),
        )),
    };
    let mut v = number(c)?;
    if c.eat_punct('/') {
        v /= number(c)?;
    }
    if !v.is_finite() {
        return Err(Error::new(
            span,
            format!("the default of `{name}` evaluates to {v}: it must be finite"),
        ));
    }
    Ok(Param {
        name,
        default: if neg { -v } else { v },
    })
}

fn parse_fields(body: TokenStream, end: Span) -> Result<Vec<FieldDecl>> {
    let mut c = Cursor::new(body, end);
    let mut out = Vec::new();
    while !c.at_end() {
        let (name, idx) = parse_indexed_name(&mut c)?;
        let mut attrs = FieldAttrs::default();
        if let Some(TokenTree::Group(g)) = c.peek() {
            if g.delimiter() == Delimiter::Parenthesis {
                let (inner, iend) = c.group(Delimiter::Parenthesis, "attributes")?;
                let mut a = Cursor::new(inner, iend);
                while !a.at_end() {
                    let at = a.ident("a field attribute")?;
                    match at.to_string().as_str() {
                        "symmetric" => attrs.symmetric = true,
                        "metric" => attrs.metric = true,
                        "conformal_factor" => attrs.conformal_factor = true,
                        other => {
                            return Err(Error::new(
                                at.span(),
                                format!("unknown field attribute `{other}`: expected `symmetric`, `metric` or `conformal_factor`"),
                            ))
                        }
                    }
                    if !a.at_end() {
                        a.expect_punct(',', "between attributes")?;
                    }
                }
            }
        }
        out.push(FieldDecl { name, idx, attrs });
        if !c.at_end() {
            c.expect_punct(',', "between field declarations")?;
        }
    }
    Ok(out)
}

/// Parses `NAME`, `NAME_ij`, `NAME^ij`, `NAME^k_ij`, `NAME_i^j` (the name with its indices).
fn parse_indexed_name(c: &mut Cursor) -> Result<(Ident, Vec<Idx>)> {
    let id = c.ident("a name")?;
    let s = id.to_string();
    let (stem, lowers) = split_lower(&s);
    if stem.is_empty() {
        return Err(Error::new(
            id.span(),
            format!("`{s}` is only indices: write the name before them, e.g. `A{s}`"),
        ));
    }
    let mut idx: Vec<Idx> = lowers
        .chars()
        .map(|l| Idx {
            letter: l,
            pos: Pos::Lo,
            span: id.span(),
        })
        .collect();
    parse_upper_suffix(c, &mut idx)?;
    Ok((Ident::new(stem, id.span()), idx))
}

/// Consumes `^ij`, `^k_ij` (possibly repeated, as in `T_i^j_k`) after a name.
fn parse_upper_suffix(c: &mut Cursor, idx: &mut Vec<Idx>) -> Result<()> {
    while c.is_punct('^') && matches!(c.peek2(), Some(TokenTree::Ident(_))) {
        c.next();
        let id = c.ident("indices")?;
        let s = id.to_string();
        let (up, lo) = match s.find('_') {
            Some(p) => (&s[..p], &s[p + 1..]),
            None => (&s[..], ""),
        };
        if up.is_empty() || !up.chars().chain(lo.chars()).all(is_index_letter) {
            return Err(Error::new(
                id.span(),
                format!(
                    "`{s}` after `^` is not a list of indices: index letters are {INDEX_LETTERS}"
                ),
            ));
        }
        idx.extend(up.chars().map(|l| Idx {
            letter: l,
            pos: Pos::Up,
            span: id.span(),
        }));
        idx.extend(lo.chars().map(|l| Idx {
            letter: l,
            pos: Pos::Lo,
            span: id.span(),
        }));
    }
    Ok(())
}

fn parse_stmt(c: &mut Cursor) -> Result<Stmt> {
    if c.is_ident("fn") {
        return parse_fn(c).map(Stmt::Fn);
    }
    if c.is_ident("dissipation")
        && matches!(c.peek2(), Some(TokenTree::Group(g)) if g.delimiter() == Delimiter::Parenthesis)
    {
        return parse_dissipation(c).map(Stmt::Dissipation);
    }
    let target = if c.is_ident("let") {
        Target::Let
    } else if c.is_ident("dt") && matches!(c.peek2(), Some(TokenTree::Ident(_))) {
        Target::Evolution
    } else {
        Target::Output
    };
    if target != Target::Output {
        c.next();
    }
    let (name, idx) = parse_indexed_name(c)?;
    c.expect_punct('=', "after the left-hand side of an equation")?;
    let rhs = parse_rhs(c, &name)?;
    Ok(Stmt::Assign(Assign {
        name,
        idx,
        rhs,
        target,
    }))
}

/// Parses `dissipation(sigma);` or `dissipation(sigma) except X, Y;`.
fn parse_dissipation(c: &mut Cursor) -> Result<Dissipation> {
    let kw = c.ident("`dissipation`")?;
    let sigma = name_in_parens(
        c,
        "`(sigma)` after `dissipation`",
        "the dissipation parameter",
        "`dissipation` takes one parameter, e.g. `dissipation(sigma);`",
    )?;
    let mut except = Vec::new();
    if c.is_ident("except") {
        c.next();
        loop {
            except.push(bare_name(c, "a field after `except`")?);
            if !c.eat_punct(',') {
                break;
            }
        }
    }
    c.expect_punct(
        ';',
        "after `dissipation(sigma)` (or its `except` list of field names)",
    )?;
    Ok(Dissipation {
        sigma,
        except,
        span: kw.span(),
    })
}

/// Parses the expression after `=` up to and including the `;` that ends the statement of
/// `name`.
fn parse_rhs(c: &mut Cursor, name: &Ident) -> Result<Expr> {
    let start = c.pos;
    while !c.at_end() && !c.is_punct(';') {
        c.next();
    }
    if c.at_end() {
        return Err(Error::new(
            name.span(),
            "missing `;` at the end of this equation",
        ));
    }
    let semi = c.span();
    let toks = &c.toks[start..c.pos];
    if let Some(e) = missing_semicolon(toks) {
        return Err(e);
    }
    let body: TokenStream = toks.iter().cloned().collect();
    c.next();
    if body.is_empty() {
        return Err(Error::new(semi, "missing right-hand side"));
    }
    parse_expr_stream(body, semi)
}

/// Two statements run together (`let a = x` then `b = y;`): the tokens up to the next `;`
/// hold a statement start, `let`, `fn` or the left-hand side before a `=`. Points at the end
/// of the statement that lacks its `;`.
fn missing_semicolon(toks: &[TokenTree]) -> Option<Error> {
    let is_punct = |t: &TokenTree, ch: char| matches!(t, TokenTree::Punct(p) if p.as_char() == ch);
    let is_ident = |t: &TokenTree| matches!(t, TokenTree::Ident(_));
    let q = toks.iter().position(|t| {
        is_punct(t, '=') || matches!(t, TokenTree::Ident(i) if i == "let" || i == "fn")
    })?;
    let mut p = q;
    if is_punct(&toks[q], '=') {
        // Back over the left-hand side: `name`, then `^ indices` pairs, then `let`.
        p = q.checked_sub(1).filter(|&p| is_ident(&toks[p]))?;
        while p >= 2 && is_punct(&toks[p - 1], '^') && is_ident(&toks[p - 2]) {
            p -= 2;
        }
        if p >= 1 && matches!(&toks[p - 1], TokenTree::Ident(i) if i == "let") {
            p -= 1;
        }
    }
    let last = toks[..p].last()?;
    let next: String = toks[p..=q]
        .iter()
        .map(|t| t.to_string())
        .collect::<Vec<_>>()
        .join(" ");
    Some(Error::new(
        last.span(),
        format!("missing `;` at the end of this statement (before `{next}`)"),
    ))
}

/// A scalar name: a function or one of its arguments, which cannot carry indices.
fn scalar_name(c: &mut Cursor, what: &str) -> Result<Ident> {
    let id = c.ident(what)?;
    let s = id.to_string();
    if !split_lower(&s).1.is_empty() || c.is_punct('^') {
        return Err(Error::new(
            id.span(),
            format!("`{s}` has indices, but {what}s are scalars: write a name without `_ij` or `^i` (index letters are {INDEX_LETTERS})"),
        ));
    }
    Ok(id)
}

/// A name written without indices where the grammar takes a name alone (`advec(shift)`,
/// `except Theta`): `what` says what it names.
fn bare_name(c: &mut Cursor, what: &str) -> Result<Ident> {
    let id = c.ident(what)?;
    let s = id.to_string();
    let (stem, suffix) = split_lower(&s);
    if !suffix.is_empty() || c.is_punct('^') {
        return Err(Error::new(
            id.span(),
            format!("write {what} as its name alone, without indices (`{stem}`)"),
        ));
    }
    Ok(id)
}

/// The one name in the parentheses that come next (`(sigma)`, `(shift)`): `group` says what
/// the parentheses are, `what` what the name names, `one` the error for more than a name.
fn name_in_parens(c: &mut Cursor, group: &str, what: &str, one: &str) -> Result<Ident> {
    let (inner, end) = c.group(Delimiter::Parenthesis, group)?;
    let mut a = Cursor::new(inner, end);
    let name = bare_name(&mut a, what)?;
    if !a.at_end() {
        return Err(Error::new(a.span(), one));
    }
    Ok(name)
}

/// Parses `fn name(a, b) = expr;` (after the `fn` keyword is seen).
fn parse_fn(c: &mut Cursor) -> Result<FnDef> {
    c.next();
    let name = scalar_name(c, "function name")?;
    let (args_ts, aend) = c.group(
        Delimiter::Parenthesis,
        "the argument list `(x, y)` after the function name",
    )?;
    let mut a = Cursor::new(args_ts, aend);
    let mut args: Vec<Ident> = Vec::new();
    while !a.at_end() {
        let arg = scalar_name(&mut a, "function argument")?;
        if args.contains(&arg) {
            return Err(Error::new(
                arg.span(),
                format!("argument `{arg}` of `{name}` is declared twice"),
            ));
        }
        args.push(arg);
        if !a.at_end() {
            a.expect_punct(',', "between function arguments")?;
        }
    }
    c.expect_punct('=', "after the argument list of a function")?;
    let body = parse_rhs(c, &name)?;
    Ok(FnDef { name, args, body })
}

fn parse_expr_stream(ts: TokenStream, end: Span) -> Result<Expr> {
    let mut c = Cursor::new(ts, end);
    let e = parse_expr(&mut c)?;
    if !c.at_end() {
        return Err(Error::new(c.span(), "unexpected token in expression"));
    }
    Ok(e)
}

fn parse_expr(c: &mut Cursor) -> Result<Expr> {
    let mut lhs = if c.is_punct('-') {
        let span = c.span();
        c.next();
        Expr::Neg(Box::new(parse_term(c)?), span)
    } else {
        c.eat_punct('+');
        parse_term(c)?
    };
    loop {
        let sub = if c.is_punct('+') {
            false
        } else if c.is_punct('-') {
            true
        } else {
            break;
        };
        c.next();
        let rhs = parse_term(c)?;
        lhs = Expr::Add(Box::new(lhs), Box::new(rhs), sub);
    }
    Ok(lhs)
}

fn starts_atom(c: &Cursor) -> bool {
    match c.peek() {
        Some(TokenTree::Ident(_)) | Some(TokenTree::Literal(_)) => true,
        Some(TokenTree::Group(g)) => g.delimiter() == Delimiter::Parenthesis,
        _ => false,
    }
}

fn parse_term(c: &mut Cursor) -> Result<Expr> {
    let mut lhs = parse_power(c)?;
    loop {
        if c.eat_punct('*') {
            lhs = Expr::Mul(Box::new(lhs), Box::new(parse_power(c)?));
        } else if c.is_punct('/') {
            let span = c.span();
            c.next();
            lhs = Expr::Div(Box::new(lhs), Box::new(parse_power(c)?), span);
        } else if starts_atom(c) {
            lhs = Expr::Mul(Box::new(lhs), Box::new(parse_power(c)?));
        } else {
            break;
        }
    }
    Ok(lhs)
}

fn parse_power(c: &mut Cursor) -> Result<Expr> {
    let base = parse_atom(c)?;
    if c.is_punct('^') {
        let span = c.span();
        c.next();
        let neg = c.eat_punct('-');
        let lit_span = c.span();
        let n: i32 = match c.next() {
            Some(TokenTree::Literal(l)) => l.to_string().parse().map_err(|_| {
                Error::new(
                    lit_span,
                    "a power must be an integer, e.g. `K^2` (use `sqrt(x)` for roots)",
                )
            })?,
            Some(TokenTree::Group(g)) if g.delimiter() == Delimiter::Parenthesis => {
                let mut inner = Cursor::new(g.stream(), g.span_close());
                let ineg = inner.eat_punct('-');
                match (inner.next(), inner.at_end()) {
                    (Some(TokenTree::Literal(l)), true) => {
                        let v: i32 = l.to_string().parse().map_err(|_| {
                            Error::new(lit_span, "a power must be an integer, e.g. `K^2`")
                        })?;
                        if ineg {
                            -v
                        } else {
                            v
                        }
                    }
                    _ => {
                        return Err(Error::new(
                            lit_span,
                            "a power must be an integer, e.g. `K^2`",
                        ))
                    }
                }
            }
            _ => {
                return Err(Error::new(
                    lit_span,
                    "expected an integer power or indices after `^`",
                ))
            }
        };
        return Ok(Expr::Pow(Box::new(base), if neg { -n } else { n }, span));
    }
    Ok(base)
}

fn parse_number(l: &proc_macro2::Literal) -> Result<f64> {
    let s = l.to_string().replace('_', "");
    let s = s.trim_end_matches("f64");
    s.parse::<f64>()
        .map_err(|_| Error::new(l.span(), format!("`{l}` is not a number")))
}

fn parse_atom(c: &mut Cursor) -> Result<Expr> {
    let span = c.span();
    match c.peek().cloned() {
        Some(TokenTree::Literal(l)) => {
            c.next();
            Ok(Expr::Num {
                value: parse_number(&l)?,
                span,
            })
        }
        Some(TokenTree::Group(g)) if g.delimiter() == Delimiter::Parenthesis => {
            c.next();
            parse_expr_stream(g.stream(), g.span_close())
        }
        Some(TokenTree::Ident(id)) => {
            let s = id.to_string();
            let (stem, lowers) = split_lower(&s);
            if stem == "d" && !lowers.is_empty() {
                if lowers.len() != 1 {
                    return Err(Error::new(
                        id.span(),
                        format!(
                            "write second derivatives as `d_{} d_{} X`, one index per `d`",
                            &lowers[..1],
                            &lowers[1..2]
                        ),
                    ));
                }
                c.next();
                let axis = Idx {
                    letter: lowers.chars().next().unwrap(),
                    pos: Pos::Lo,
                    span,
                };
                let inner = parse_atom(c)?;
                return Ok(match inner {
                    Expr::Deriv {
                        mut axes, target, ..
                    } => {
                        axes.insert(0, axis);
                        Expr::Deriv { axes, target, span }
                    }
                    other => Expr::Deriv {
                        axes: vec![axis],
                        target: Box::new(other),
                        span,
                    },
                });
            }
            let paren_next = matches!(c.peek2(), Some(TokenTree::Group(g)) if g.delimiter() == Delimiter::Parenthesis);
            if s == "dissipation" && paren_next {
                return Err(Error::new(
                    id.span(),
                    "`dissipation(sigma)` is not an expression: write it as a statement of its own, `dissipation(sigma);`, and it adds Kreiss–Oliger dissipation to every `dt` output",
                ));
            }
            if s == "advec" && paren_next {
                c.next();
                let vector = name_in_parens(
                    c,
                    "`(vector)` after `advec`",
                    "the advecting vector field",
                    "`advec` takes the name of one vector field, e.g. `advec(shift) K`",
                )?;
                if !starts_atom(c) {
                    return Err(Error::new(
                        c.span(),
                        "expected the advected field after `advec(vector)`, e.g. `advec(shift) K`",
                    ));
                }
                let target = parse_atom(c)?;
                return Ok(Expr::Advec {
                    vector,
                    target: Box::new(target),
                    span,
                });
            }
            if paren_next {
                c.next();
                let (args_ts, aend) = c.group(Delimiter::Parenthesis, "arguments")?;
                let mut a = Cursor::new(args_ts, aend);
                let mut args = Vec::new();
                while !a.at_end() {
                    let start = a.pos;
                    while !a.at_end() && !a.is_punct(',') {
                        a.next();
                    }
                    let arg: TokenStream = a.toks[start..a.pos].iter().cloned().collect();
                    args.push(parse_expr_stream(arg, aend)?);
                    a.eat_punct(',');
                }
                let mut idx = Vec::new();
                if let Some(TokenTree::Ident(sfx)) = c.peek().cloned() {
                    let t = sfx.to_string();
                    if let Some(rest) = t.strip_prefix('_') {
                        if !rest.is_empty() && rest.chars().all(is_index_letter) {
                            c.next();
                            idx.extend(rest.chars().map(|l| Idx {
                                letter: l,
                                pos: Pos::Lo,
                                span: sfx.span(),
                            }));
                        }
                    }
                }
                parse_upper_suffix(c, &mut idx)?;
                return Ok(Expr::Call {
                    func: Ident::new(&s, id.span()),
                    args,
                    idx,
                });
            }
            let (name, idx) = parse_indexed_name(c)?;
            Ok(Expr::Ref { name, idx })
        }
        _ => Err(Error::new(
            span,
            "expected a number, a name, a derivative `d_i X` or `( ... )`",
        )),
    }
}
