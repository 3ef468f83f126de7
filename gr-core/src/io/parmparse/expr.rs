//! The expressions of AMReX's `Parser` (reals) and `IParser` (integers), after their grammar
//! (`Src/Base/Parser/amrex_parser.y`, `amrex_iparser.y`).

use super::{is_space, Cow, MAX_EXPR_DEPTH};

/// Which parser: `IParser` for integers, `Parser` for reals.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Mode {
    Int,
    Float,
}

/// A binary operator.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Op {
    Add,
    Sub,
    Mul,
    Div,
    FloorDiv,
    Pow,
    Lt,
    Gt,
    Le,
    Ge,
    Eq,
    Ne,
    And,
    Or,
}

/// A function.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Func {
    Sqrt,
    Exp,
    Log,
    Log10,
    Sin,
    Cos,
    Tan,
    Asin,
    Acos,
    Atan,
    Sinh,
    Cosh,
    Tanh,
    Asinh,
    Acosh,
    Atanh,
    Abs,
    Floor,
    Ceil,
    Pow,
    Atan2,
    Heaviside,
    Min,
    Max,
    Fmod,
    If,
}

impl Func {
    fn arity(self) -> usize {
        match self {
            Func::Pow | Func::Atan2 | Func::Heaviside | Func::Min | Func::Max | Func::Fmod => 2,
            Func::If => 3,
            _ => 1,
        }
    }
}

/// An expression.
#[derive(Clone, Debug, PartialEq)]
pub(super) enum Expr {
    Num(String),
    Sym(String),
    Neg(Box<Expr>),
    Bin(Op, Box<Expr>, Box<Expr>),
    Call(Func, Vec<Expr>),
}

#[derive(Clone, Debug, PartialEq)]
enum Tok {
    Num(String),
    Sym(String),
    Func(Func, &'static str),
    Op(Op),
    LParen,
    RParen,
    Comma,
}

/// The function of the name `s` in `mode`; an error for the functions of AMReX's
/// `Parser` that are not supported here.
fn keyword(s: &str, mode: Mode) -> Result<Option<Tok>, String> {
    use Func::*;
    let f = |f, name| Ok(Some(Tok::Func(f, name)));
    match (mode, s) {
        (_, "and") => return Ok(Some(Tok::Op(Op::And))),
        (_, "or") => return Ok(Some(Tok::Op(Op::Or))),
        (_, "abs") => return f(Abs, "abs"),
        (_, "min") => return f(Min, "min"),
        (_, "max") => return f(Max, "max"),
        (_, "if") => return f(If, "if"),
        (Mode::Int, "iabs") => return f(Abs, "iabs"),
        (Mode::Int, _) => return Ok(None),
        _ => {}
    }
    match s {
        "sqrt" => f(Sqrt, "sqrt"),
        "exp" => f(Exp, "exp"),
        "log" => f(Log, "log"),
        "log10" => f(Log10, "log10"),
        "sin" => f(Sin, "sin"),
        "cos" => f(Cos, "cos"),
        "tan" => f(Tan, "tan"),
        "asin" => f(Asin, "asin"),
        "acos" => f(Acos, "acos"),
        "atan" => f(Atan, "atan"),
        "sinh" => f(Sinh, "sinh"),
        "cosh" => f(Cosh, "cosh"),
        "tanh" => f(Tanh, "tanh"),
        "asinh" => f(Asinh, "asinh"),
        "acosh" => f(Acosh, "acosh"),
        "atanh" => f(Atanh, "atanh"),
        "fabs" => f(Abs, "fabs"),
        "floor" => f(Floor, "floor"),
        "ceil" => f(Ceil, "ceil"),
        "pow" => f(Pow, "pow"),
        "atan2" => f(Atan2, "atan2"),
        "heaviside" => f(Heaviside, "heaviside"),
        "fmod" => f(Fmod, "fmod"),
        "erf" | "jn" | "comp_ellint_1" | "comp_ellint_2" => Err(format!(
            "the AMReX Parser function `{s}` is not supported here"
        )),
        _ => Ok(None),
    }
}

/// The length of `[eE][+-]?[0-9]+` at `i`, or 0.
fn exponent(b: &[u8], i: usize) -> usize {
    if !matches!(b.get(i), Some(b'e' | b'E')) {
        return 0;
    }
    let mut j = i + 1;
    if matches!(b.get(j), Some(b'+' | b'-')) {
        j += 1;
    }
    let d = b[j.min(b.len())..]
        .iter()
        .take_while(|c| c.is_ascii_digit())
        .count();
    if d == 0 {
        0
    } else {
        j + d - i
    }
}

/// The length of the longest number of the parsers' lexers at `i`: `[0-9]+.[0-9]*EXP?`,
/// `.?[0-9]+EXP?`, and for integers `[0-9][0-9']*`.
fn number_len(b: &[u8], i: usize, mode: Mode) -> usize {
    let digits = |j: usize| {
        b[j.min(b.len())..]
            .iter()
            .take_while(|c| c.is_ascii_digit())
            .count()
    };
    let mut best = 0;
    let d = digits(i);
    if d > 0 && b.get(i + d) == Some(&b'.') {
        let j = i + d + 1;
        let j = j + digits(j);
        best = best.max(j + exponent(b, j) - i);
    }
    let dot = usize::from(b.get(i) == Some(&b'.'));
    let d = digits(i + dot);
    if d > 0 {
        let j = i + dot + d;
        best = best.max(j + exponent(b, j) - i);
    }
    if mode == Mode::Int && b.get(i).is_some_and(u8::is_ascii_digit) {
        let n = b[i..]
            .iter()
            .take_while(|&&c| c.is_ascii_digit() || c == b'\'')
            .count();
        best = best.max(n);
    }
    best
}

fn lex(s: &str, mode: Mode) -> Result<Vec<Tok>, String> {
    let b = s.as_bytes();
    let mut toks = Vec::new();
    let mut i = 0;
    while let Some(&c) = b.get(i) {
        let two = b.get(i..i + 2);
        let op2 = match two {
            Some(b"**") => Some(Op::Pow),
            Some(b"<=") => Some(Op::Le),
            Some(b">=") => Some(Op::Ge),
            Some(b"==") => Some(Op::Eq),
            Some(b"!=") => Some(Op::Ne),
            Some(b"//") if mode == Mode::Int => Some(Op::FloorDiv),
            Some(b"//") => break, // a comment, in AMReX's `Parser`
            _ => None,
        };
        if let Some(op) = op2 {
            toks.push(Tok::Op(op));
            i += 2;
            continue;
        }
        let tok = match c {
            c if is_space(c) => {
                i += 1;
                continue;
            }
            // A line continuation, which AMReX's lexers skip.
            b'\\' if b.get(i + 1) == Some(&b'\n') => {
                i += 2;
                continue;
            }
            b'+' => Tok::Op(Op::Add),
            b'-' => Tok::Op(Op::Sub),
            b'*' => Tok::Op(Op::Mul),
            b'/' => Tok::Op(Op::Div),
            b'^' => Tok::Op(Op::Pow),
            b'<' => Tok::Op(Op::Lt),
            b'>' => Tok::Op(Op::Gt),
            b'(' => Tok::LParen,
            b')' => Tok::RParen,
            b',' => Tok::Comma,
            b'=' | b';' => {
                return Err(format!(
                    "the AMReX Parser's assignments and `;` lists are not supported \
                     here (`{}`)",
                    c as char
                ))
            }
            c if c.is_ascii_alphabetic() || c == b'_' => {
                let n = b[i..]
                    .iter()
                    .take_while(|&&c| c.is_ascii_alphanumeric() || c == b'_' || c == b'.')
                    .count();
                let name = &s[i..i + n];
                i += n;
                toks.push(keyword(name, mode)?.unwrap_or_else(|| Tok::Sym(name.to_owned())));
                continue;
            }
            _ => {
                let n = number_len(b, i, mode);
                if n == 0 {
                    let ch = s[i..].chars().next().unwrap_or('?');
                    return Err(format!("unexpected character `{ch}`"));
                }
                toks.push(Tok::Num(s[i..i + n].to_owned()));
                i += n;
                continue;
            }
        };
        toks.push(tok);
        i += 1;
    }
    Ok(toks)
}

/// A recursive-descent parser with the precedences of `amrex_parser.y`: `or` < `and` <
/// `== !=` < `< > <= >=` < `+ -` < `* / //` < unary `- +` < `**` (right-associative).
struct Parser {
    toks: Vec<Tok>,
    pos: usize,
    depth: usize,
}

impl Parser {
    fn peek(&self) -> Option<&Tok> {
        self.toks.get(self.pos)
    }

    fn eat(&mut self, t: &Tok) -> bool {
        if self.peek() == Some(t) {
            self.pos += 1;
            true
        } else {
            false
        }
    }

    fn expect(&mut self, t: &Tok, what: &str) -> Result<(), String> {
        if self.eat(t) {
            Ok(())
        } else {
            Err(format!("expected {what}, found {}", self.found()))
        }
    }

    fn found(&self) -> Cow<'static, str> {
        match self.peek() {
            None => "the end".into(),
            Some(Tok::Num(s) | Tok::Sym(s)) => format!("`{s}`").into(),
            Some(Tok::Func(_, name)) => format!("`{name}`").into(),
            Some(Tok::LParen) => "`(`".into(),
            Some(Tok::RParen) => "`)`".into(),
            Some(Tok::Comma) => "`,`".into(),
            Some(Tok::Op(op)) => format!("the operator {op:?}").into(),
        }
    }

    /// A left-associative level: operands by `next`, operators in `ops`.
    fn left(
        &mut self,
        ops: &[Op],
        next: fn(&mut Self) -> Result<Expr, String>,
    ) -> Result<Expr, String> {
        let mut e = next(self)?;
        while let Some(Tok::Op(op)) = self.peek() {
            let op = *op;
            if !ops.contains(&op) {
                break;
            }
            self.pos += 1;
            let r = next(self)?;
            e = Expr::Bin(op, Box::new(e), Box::new(r));
        }
        Ok(e)
    }

    fn expr(&mut self) -> Result<Expr, String> {
        self.depth += 1;
        if self.depth > MAX_EXPR_DEPTH {
            return Err(format!("nested more than {MAX_EXPR_DEPTH} deep"));
        }
        let e = self.or();
        self.depth -= 1;
        e
    }

    fn or(&mut self) -> Result<Expr, String> {
        self.left(&[Op::Or], Self::and)
    }

    fn and(&mut self) -> Result<Expr, String> {
        self.left(&[Op::And], Self::equality)
    }

    fn equality(&mut self) -> Result<Expr, String> {
        self.left(&[Op::Eq, Op::Ne], Self::relation)
    }

    fn relation(&mut self) -> Result<Expr, String> {
        self.left(&[Op::Lt, Op::Gt, Op::Le, Op::Ge], Self::sum)
    }

    fn sum(&mut self) -> Result<Expr, String> {
        self.left(&[Op::Add, Op::Sub], Self::product)
    }

    fn product(&mut self) -> Result<Expr, String> {
        self.left(&[Op::Mul, Op::Div, Op::FloorDiv], Self::unary)
    }

    fn unary(&mut self) -> Result<Expr, String> {
        self.depth += 1;
        if self.depth > MAX_EXPR_DEPTH {
            return Err(format!("nested more than {MAX_EXPR_DEPTH} deep"));
        }
        let e = if self.eat(&Tok::Op(Op::Sub)) {
            self.unary().map(|e| Expr::Neg(Box::new(e)))
        } else if self.eat(&Tok::Op(Op::Add)) {
            self.unary()
        } else {
            self.power()
        };
        self.depth -= 1;
        e
    }

    fn power(&mut self) -> Result<Expr, String> {
        let base = self.primary()?;
        if self.eat(&Tok::Op(Op::Pow)) {
            let exp = self.unary()?;
            return Ok(Expr::Bin(Op::Pow, Box::new(base), Box::new(exp)));
        }
        Ok(base)
    }

    fn primary(&mut self) -> Result<Expr, String> {
        let Some(t) = self.peek().cloned() else {
            return Err("the expression ends too early".into());
        };
        match t {
            Tok::Num(s) => {
                self.pos += 1;
                Ok(Expr::Num(s))
            }
            Tok::Sym(s) => {
                self.pos += 1;
                Ok(Expr::Sym(s))
            }
            Tok::LParen => {
                self.pos += 1;
                let e = self.expr()?;
                self.expect(&Tok::RParen, "`)`")?;
                Ok(e)
            }
            Tok::Func(f, name) => {
                self.pos += 1;
                self.expect(&Tok::LParen, &format!("`(` after `{name}`"))?;
                let mut args = vec![self.expr()?];
                for _ in 1..f.arity() {
                    self.expect(&Tok::Comma, &format!("`,` in `{name}(...)`"))?;
                    args.push(self.expr()?);
                }
                self.expect(&Tok::RParen, &format!("`)` closing `{name}(...)`"))?;
                Ok(Expr::Call(f, args))
            }
            _ => Err(format!("unexpected {}", self.found())),
        }
    }
}

/// Parses `s` as an expression of `mode`'s parser.
pub(super) fn parse(s: &str, mode: Mode) -> Result<Expr, String> {
    let toks = lex(s, mode)?;
    if toks.is_empty() {
        return Err("empty".into());
    }
    let mut p = Parser {
        toks,
        pos: 0,
        depth: 0,
    };
    let e = p.expr()?;
    if p.pos != p.toks.len() {
        return Err(format!(
            "unexpected {} after a complete expression",
            p.found()
        ));
    }
    Ok(e)
}

/// A number of the integer parser as an integer, as `iparser_atoll` reads it: digit
/// separators `'` dropped, and a decimal point or exponent only where the digits make an
/// exact integer (`1e3`, `1.5e1`, `123.`).
fn int_literal(s: &str) -> Result<i64, String> {
    let not_int = || format!("`{s}` is not an integer");
    let range = || format!("`{s}` is out of the range of a 64-bit integer");
    let t: String = s.chars().filter(|&c| c != '\'').collect();
    let (mant, exp) = match t.find(['e', 'E']) {
        Some(i) => (
            &t[..i],
            Some(t[i + 1..].parse::<i64>().map_err(|_| range())?),
        ),
        None => (&t[..], None),
    };
    let (int, frac) = mant.split_once('.').unwrap_or((mant, ""));
    let shift = match exp {
        None if !frac.is_empty() => return Err(not_int()),
        None => 0,
        Some(e) => e
            .checked_sub(i64::try_from(frac.len()).map_err(|_| range())?)
            .ok_or_else(range)?,
    };
    if shift < 0 {
        return Err(not_int());
    }
    let digits = format!("{int}{frac}");
    let digits = digits.trim_start_matches('0');
    if digits.is_empty() {
        return Ok(0);
    }
    let zeros = usize::try_from(shift).map_err(|_| range())?;
    if digits.len().saturating_add(zeros) > 19 {
        return Err(range());
    }
    format!("{digits}{}", "0".repeat(zeros))
        .parse()
        .map_err(|_| range())
}

/// Evaluates an expression of the integer parser; `sym` gives the value of a name.
pub(super) fn eval_int(
    e: &Expr,
    sym: &mut dyn FnMut(&str) -> Result<i64, String>,
) -> Result<i64, String> {
    let overflow = || "integer overflow".to_owned();
    match e {
        Expr::Num(s) => int_literal(s),
        Expr::Sym(s) => sym(s),
        Expr::Neg(a) => eval_int(a, sym)?.checked_neg().ok_or_else(overflow),
        Expr::Bin(op, a, b) => {
            let x = eval_int(a, sym)?;
            let y = eval_int(b, sym)?;
            let t = |c: bool| i64::from(c);
            match op {
                Op::Add => x.checked_add(y).ok_or_else(overflow),
                Op::Sub => x.checked_sub(y).ok_or_else(overflow),
                Op::Mul => x.checked_mul(y).ok_or_else(overflow),
                Op::Div | Op::FloorDiv if y == 0 => Err("division by zero".into()),
                Op::Div => x.checked_div(y).ok_or_else(overflow),
                Op::FloorDiv => {
                    let q = x.checked_div(y).ok_or_else(overflow)?;
                    Ok(if q * y != x && ((x < 0) != (y < 0)) {
                        q - 1
                    } else {
                        q
                    })
                }
                // As `IParser`: a negative power is 0.
                Op::Pow if y < 0 => Ok(0),
                Op::Pow => match u32::try_from(y) {
                    Ok(y) => x.checked_pow(y).ok_or_else(overflow),
                    Err(_) if x == 0 || x == 1 => Ok(x),
                    Err(_) if x == -1 => Ok(if y % 2 == 0 { 1 } else { -1 }),
                    Err(_) => Err(overflow()),
                },
                Op::Lt => Ok(t(x < y)),
                Op::Gt => Ok(t(x > y)),
                Op::Le => Ok(t(x <= y)),
                Op::Ge => Ok(t(x >= y)),
                Op::Eq => Ok(t(x == y)),
                Op::Ne => Ok(t(x != y)),
                Op::And => Ok(t(x != 0 && y != 0)),
                Op::Or => Ok(t(x != 0 || y != 0)),
            }
        }
        Expr::Call(f, args) => {
            let v = args
                .iter()
                .map(|a| eval_int(a, sym))
                .collect::<Result<Vec<_>, _>>()?;
            match (f, v.as_slice()) {
                (Func::Abs, [x]) => x.checked_abs().ok_or_else(overflow),
                (Func::Min, [x, y]) => Ok(*x.min(y)),
                (Func::Max, [x, y]) => Ok(*x.max(y)),
                (Func::If, [c, x, y]) => Ok(if *c != 0 { *x } else { *y }),
                _ => Err(format!("`{f:?}` is not a function of integers")),
            }
        }
    }
}

/// Evaluates an expression of the real parser; `sym` gives the value of a name.
pub(super) fn eval_float(
    e: &Expr,
    sym: &mut dyn FnMut(&str) -> Result<f64, String>,
) -> Result<f64, String> {
    match e {
        Expr::Num(s) => s
            .parse()
            .map_err(|_| format!("cannot read the number `{s}`")),
        Expr::Sym(s) => sym(s),
        Expr::Neg(a) => Ok(-eval_float(a, sym)?),
        Expr::Bin(op, a, b) => {
            let x = eval_float(a, sym)?;
            let y = eval_float(b, sym)?;
            let t = |c: bool| if c { 1.0 } else { 0.0 };
            Ok(match op {
                Op::Add => x + y,
                Op::Sub => x - y,
                Op::Mul => x * y,
                Op::Div => x / y,
                Op::FloorDiv => (x / y).floor(),
                Op::Pow => x.powf(y),
                Op::Lt => t(x < y),
                Op::Gt => t(x > y),
                Op::Le => t(x <= y),
                Op::Ge => t(x >= y),
                Op::Eq => t(x == y),
                Op::Ne => t(x != y),
                Op::And => t(x != 0.0 && y != 0.0),
                Op::Or => t(x != 0.0 || y != 0.0),
            })
        }
        Expr::Call(f, args) => {
            let v = args
                .iter()
                .map(|a| eval_float(a, sym))
                .collect::<Result<Vec<_>, _>>()?;
            let r = match (f, v.as_slice()) {
                (Func::Sqrt, [x]) => x.sqrt(),
                (Func::Exp, [x]) => x.exp(),
                (Func::Log, [x]) => x.ln(),
                (Func::Log10, [x]) => x.log10(),
                (Func::Sin, [x]) => x.sin(),
                (Func::Cos, [x]) => x.cos(),
                (Func::Tan, [x]) => x.tan(),
                (Func::Asin, [x]) => x.asin(),
                (Func::Acos, [x]) => x.acos(),
                (Func::Atan, [x]) => x.atan(),
                (Func::Sinh, [x]) => x.sinh(),
                (Func::Cosh, [x]) => x.cosh(),
                (Func::Tanh, [x]) => x.tanh(),
                (Func::Asinh, [x]) => x.asinh(),
                (Func::Acosh, [x]) => x.acosh(),
                (Func::Atanh, [x]) => x.atanh(),
                (Func::Abs, [x]) => x.abs(),
                (Func::Floor, [x]) => x.floor(),
                (Func::Ceil, [x]) => x.ceil(),
                (Func::Pow, [x, y]) => x.powf(*y),
                (Func::Atan2, [x, y]) => x.atan2(*y),
                (Func::Heaviside, [x, y]) => {
                    if *x < 0.0 {
                        0.0
                    } else if *x > 0.0 {
                        1.0
                    } else {
                        *y
                    }
                }
                (Func::Min, [x, y]) => {
                    if x < y {
                        *x
                    } else {
                        *y
                    }
                }
                (Func::Max, [x, y]) => {
                    if x > y {
                        *x
                    } else {
                        *y
                    }
                }
                (Func::Fmod, [x, y]) => x % y,
                (Func::If, [c, x, y]) => {
                    if *c != 0.0 {
                        *x
                    } else {
                        *y
                    }
                }
                _ => return Err(format!("wrong number of arguments to `{f:?}`")),
            };
            Ok(r)
        }
    }
}
