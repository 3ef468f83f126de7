//! AMReX ParmParse parameter files (the `inputs` / `params.txt` files of GRTeclyn and other
//! AMReX codes), and the same settings written as TOML.
//!
//! # The ParmParse format
//!
//! A file is a series of definitions `key = value value ...`, read as AMReX's `ParmParse`
//! reads it (`Src/Base/AMReX_ParmParse.cpp` of AMReX at commit 92679ba, October 2024, the
//! version GRTeclyn's data in `shared/data/grteclyn` was made with):
//!
//! - **Tokens** are separated by whitespace. `=` is a token of its own wherever it is, so
//!   `a=1` is `a = 1`. A token that starts with a letter and holds only letters, digits and
//!   `_ . [ ] + -` is a name; any other token is a value, and runs to the next whitespace or
//!   `=`.
//! - **Several definitions on one line** are allowed: in `a = 1 2 b = 3` the token before each
//!   `=` is the key of a new definition (`a = [1, 2]`, `b = [3]`).
//! - **Comments**: `#` starts a comment to the end of the line, where a token would start
//!   (at the start of a line, after whitespace or after `=`); inside a token it is an ordinary
//!   character (`a = 1#x` defines `a` as the one value `1#x`).
//! - **Lines**: a definition's values must all be on the line of its `=`; a ` \` at the end
//!   of a line continues it on the next. Values that run onto a later line without one are an
//!   error (it is usually a line that lacks its `key =`).
//! - **Quoted strings**: `"..."` is one value, without the quotes, and may hold spaces, `=`,
//!   `#` and line breaks; there are no escapes (the next `"` ends it). A token that starts
//!   with `(` runs to the matching `)`, spaces included (AMReX's boxes and `IntVect`s,
//!   `((0,0) (5,5))`).
//! - **Redefinition**: a key defined again replaces its earlier definition (AMReX keeps every
//!   definition, and a plain query reads the last).
//! - **`FILE = name`** includes the file `name` at that point (its definitions come before
//!   the ones that follow, so these can override them). A relative name is taken relative to
//!   the directory of the file that includes it (AMReX takes it relative to the working
//!   directory, after the prefix `AMREX_INPUTS_FILE_PREFIX`, which is not read here).
//! - **`#if AMREX_SPACEDIM op D`**, `#elif`, `#else` and `#endif` lines (op one of `<`, `>`,
//!   `==`, `<=`, `>=`, D in 1–3, the condition optionally in parentheses) keep or drop the
//!   lines between them, with `AMREX_SPACEDIM` = 3 (GRTeclyn's only dimension).
//!
//! Values are kept as text and read when asked for:
//!
//! - **Numbers** ([`ParmParse::f64`], [`ParmParse::f64s`]): `[+-]digits[.[digits]][e[+-]digits]`
//!   or `[+-].digits[e[+-]digits]` (`0.`, `.5`, `1e-4`, `+2.5E3`), and `nan`, `inf`, `-inf`.
//!   No Fortran `d` exponents (`1.0d3`), no hexadecimal.
//! - **Integers** ([`ParmParse::int`], [`ParmParse::ints`]): `[+-]digits`; as in AMReX, also a
//!   number in the above form that is an exact integer by its digits (`1e3` = 1000, `123.` =
//!   123, but not `2.0`).
//! - **Expressions**: a value that is not a plain number is evaluated as an expression of
//!   AMReX's `Parser` (reals) or `IParser` (integers), as AMReX does: `+ - * / ^ **`,
//!   parentheses, `< > <= >= == != and or` (1 or 0), the functions `sqrt exp log log10 sin
//!   cos tan asin acos atan sinh cosh tanh asinh acosh atanh abs fabs floor ceil pow atan2
//!   heaviside min max fmod if` (reals; `//` starts a comment there) and `abs iabs min max
//!   if` with `//` as floor division (integers, where `/` truncates), and names of other keys,
//!   which stand for the first value of that key (`n_cell = 128` then `amr.n_cell = n_cell*2
//!   8 16**2`). Each value is one expression, so it must hold no spaces unless quoted.
//!   AMReX's `erf`, `jn`, `comp_ellint_1`, `comp_ellint_2`, assignments and `;` lists are not
//!   supported and are errors.
//! - **Booleans** ([`ParmParse::bool`]): `true`, `t`, `false`, `f` in any case, or a number,
//!   true when it is not 0 (`1`, `0`, `0.0`).
//! - **Strings** ([`ParmParse::string`], [`ParmParse::strings`]): any value, as written.
//!
//! The getters are stricter than AMReX's in one way: a getter of one value, or of `n`
//! values, is an error when the key has another number of values (AMReX reads the first ones
//! and ignores the rest).
//!
//! Not supported, with an error naming the line: Fortran namelist blocks (a line that starts
//! with `&`, which AMReX hands to Fortran), `FILE =` with more than one value, an include of
//! a file that includes itself, an `#if` without `#endif` and an `#else`, `#elif` or `#endif`
//! without `#if`.
//!
//! # The TOML form
//!
//! The same settings as TOML ([`ParmParse::read_toml`]): `key = value` for one value,
//! `key = [v, v, v]` for several; a value is a string, an integer, a float or a boolean
//! (arrays of these, of mixed types if need be). Tables give dotted keys: `[amr]` then
//! `plot_int = 8` is the key `amr.plot_int`, as are `amr.plot_int = 8` and
//! `amr = { plot_int = 8 }`. Values are typed: a TOML string is not read as a number, a TOML
//! float is not read as an integer; any value is read as a string (integers, floats and
//! booleans as written), and a boolean may also be given as a number, as in ParmParse. There
//! are no expressions, no includes (`FILE` is an error), and no dates or times.

use std::borrow::Cow;
use std::cell::RefCell;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use crate::error::{GrError, Result};

/// `AMREX_SPACEDIM` for the `#if AMREX_SPACEDIM ...` lines: GRTeclyn is 3-dimensional.
const SPACEDIM: u32 = 3;
/// The deepest chain of `FILE =` includes.
const MAX_INCLUDE_DEPTH: usize = 32;
/// The deepest chain of keys whose values name other keys in expressions.
const MAX_SYMBOL_DEPTH: usize = 64;
/// The deepest nesting of an expression (parentheses, unary signs, functions).
const MAX_EXPR_DEPTH: usize = 128;

/// One value of a definition.
#[derive(Clone, Debug, PartialEq)]
enum Value {
    /// A ParmParse token: untyped text.
    Token(String),
    /// A TOML string.
    Str(String),
    /// A TOML integer.
    Int(i64),
    /// A TOML float, with its text in the file.
    Float(f64, String),
    /// A TOML boolean.
    Bool(bool),
}

impl Value {
    /// The value as a string, as [`ParmParse::strings`] gives it.
    fn text(&self) -> String {
        match self {
            Value::Token(s) | Value::Str(s) => s.clone(),
            Value::Int(i) => i.to_string(),
            Value::Float(_, s) => s.clone(),
            Value::Bool(b) => b.to_string(),
        }
    }

    /// The value as an error message shows it: quoted where it is a TOML string or where
    /// it holds whitespace.
    fn shown(&self) -> String {
        match self {
            Value::Token(s) if s.is_empty() || s.bytes().any(is_space) => format!("\"{s}\""),
            Value::Str(s) => format!("\"{s}\""),
            v => v.text(),
        }
    }
}

/// The last definition of a key.
#[derive(Clone, Debug)]
struct Entry {
    /// Its values (at least one).
    values: Vec<Value>,
    /// The line of its key (1-based; 0 where unknown).
    line: usize,
    /// The file it is in, an index into [`ParmParse::files`].
    file: usize,
}

/// A parsed parameter file: each key with the values of its last definition and the line it
/// is on, and which keys have been asked for.
///
/// Getters return `Ok(None)` for a key that is not defined, and an error that names the file,
/// the line, the key, what was expected and what was found when its values do not fit.
/// Every getter (and [`ParmParse::contains`]) marks the key as used, for
/// [`ParmParse::unused`].
#[derive(Clone, Debug)]
pub struct ParmParse {
    /// The file read (or the name given to [`ParmParse::parse`]).
    path: PathBuf,
    /// The file and the files it includes, in the order they were read.
    files: Vec<PathBuf>,
    /// Key -> its last definition.
    entries: BTreeMap<String, Entry>,
    /// The keys asked for so far.
    used: RefCell<BTreeSet<String>>,
}

/// An error of the file `path` at `line`.
fn error(path: &Path, line: usize, key: Option<&str>, why: impl Into<String>) -> GrError {
    GrError::Parameter {
        path: path.to_path_buf(),
        line,
        key: key.map(str::to_owned),
        why: why.into(),
    }
}

/// Whitespace as C's `isspace` sees it.
fn is_space(c: u8) -> bool {
    matches!(c, b' ' | b'\t' | b'\n' | b'\x0b' | b'\x0c' | b'\r')
}

/// Reads a file as UTF-8 text.
fn read_text(path: &Path) -> Result<String> {
    let bytes = std::fs::read(path).map_err(|source| GrError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    String::from_utf8(bytes).map_err(|e| {
        let valid = &e.as_bytes()[..e.utf8_error().valid_up_to()];
        let line = valid.iter().filter(|&&b| b == b'\n').count() + 1;
        error(path, line, None, "the file is not UTF-8 text")
    })
}

impl ParmParse {
    /// Reads and parses the ParmParse file `path`, following its `FILE =` includes (relative
    /// to the directory of the file that names them).
    pub fn read(path: &Path) -> Result<Self> {
        let text = read_text(path)?;
        Self::parse(&text, path)
    }

    /// Parses the text of a ParmParse file; `path` is the name for messages, and `FILE =`
    /// includes are taken relative to its directory.
    pub fn parse(text: &str, path: &Path) -> Result<Self> {
        let mut b = Builder::default();
        b.file(text, path)?;
        Ok(Self {
            path: path.to_path_buf(),
            files: b.files,
            entries: b.entries,
            used: RefCell::default(),
        })
    }

    /// Reads and parses the TOML form of a parameter file (see the module documentation).
    pub fn read_toml(path: &Path) -> Result<Self> {
        let text = read_text(path)?;
        Self::parse_toml(&text, path)
    }

    /// Parses the TOML form of a parameter file; `path` is the name for messages.
    pub fn parse_toml(text: &str, path: &Path) -> Result<Self> {
        let lines = Lines::new(text);
        let doc = toml::de::DeTable::parse(text).map_err(|e| {
            let line = e.span().map_or(0, |s| lines.line(s.start));
            error(path, line, None, format!("TOML: {}", e.message()))
        })?;
        let mut entries = BTreeMap::new();
        flatten_toml(doc.get_ref(), "", path, &lines, &mut entries)?;
        Ok(Self {
            path: path.to_path_buf(),
            files: vec![path.to_path_buf()],
            entries,
            used: RefCell::default(),
        })
    }

    /// Reads `path` as TOML if its extension is `toml`, else as a ParmParse file.
    pub fn load(path: &Path) -> Result<Self> {
        if path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("toml"))
        {
            Self::read_toml(path)
        } else {
            Self::read(path)
        }
    }

    /// The file read (or the name given to [`ParmParse::parse`]).
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Whether `key` is defined; marks it as used.
    pub fn contains(&self, key: &str) -> bool {
        self.get(key).is_some()
    }

    /// The line of the last definition of `key` (1-based; 0 where the TOML parser gave no
    /// position), or `None` if it is not defined. Does not mark the key as used.
    pub fn line(&self, key: &str) -> Option<usize> {
        self.entries.get(key).map(|e| e.line)
    }

    /// The file that holds the last definition of `key` (the file read, or one it includes),
    /// or `None` if it is not defined. Does not mark the key as used.
    pub fn file(&self, key: &str) -> Option<&Path> {
        self.entries.get(key).map(|e| self.files[e.file].as_path())
    }

    /// The defined keys, sorted.
    pub fn keys(&self) -> impl Iterator<Item = &str> {
        self.entries.keys().map(String::as_str)
    }

    /// The keys defined but never asked for by a getter or [`ParmParse::contains`], sorted:
    /// for an "unknown parameter" warning.
    pub fn unused(&self) -> Vec<String> {
        let used = self.used.borrow();
        self.entries
            .keys()
            .filter(|k| !used.contains(k.as_str()))
            .cloned()
            .collect()
    }

    /// The value of `key` as a number: `Ok(None)` if it is not defined, an error unless it
    /// has exactly one value and that is a number (or an expression of one).
    pub fn f64(&self, key: &str) -> Result<Option<f64>> {
        self.one(key, "one number", |v| {
            self.eval_float(v, &mut vec![key.to_owned()])
        })
    }

    /// The values of `key` as numbers: `Ok(None)` if it is not defined, an error unless it
    /// has exactly `n` values and each is a number (or an expression of one).
    pub fn f64s(&self, key: &str, n: usize) -> Result<Option<Vec<f64>>> {
        let what = count(n, "number", "numbers");
        self.each(key, n, &what, |v| {
            self.eval_float(v, &mut vec![key.to_owned()])
        })
    }

    /// The value of `key` as an integer: `Ok(None)` if it is not defined, an error unless it
    /// has exactly one value and that is an integer (or an expression of one).
    pub fn int(&self, key: &str) -> Result<Option<i64>> {
        self.one(key, "one integer", |v| {
            self.eval_int(v, &mut vec![key.to_owned()])
        })
    }

    /// The values of `key` as integers: `Ok(None)` if it is not defined, an error unless it
    /// has exactly `n` values and each is an integer (or an expression of one).
    pub fn ints(&self, key: &str, n: usize) -> Result<Option<Vec<i64>>> {
        let what = count(n, "integer", "integers");
        self.each(key, n, &what, |v| {
            self.eval_int(v, &mut vec![key.to_owned()])
        })
    }

    /// The value of `key` as a boolean, read as AMReX reads one (`true`, `t`, `false`, `f` in
    /// any case, or a number: true unless 0): `Ok(None)` if it is not defined, an error unless
    /// it has exactly one value and that is a boolean.
    pub fn bool(&self, key: &str) -> Result<Option<bool>> {
        self.one(key, "one boolean", to_bool)
    }

    /// The value of `key` as a string: `Ok(None)` if it is not defined, an error unless it has
    /// exactly one value.
    pub fn string(&self, key: &str) -> Result<Option<String>> {
        self.one(key, "one value", |v| Ok(v.text()))
    }

    /// The values of `key` as strings, however many it has (at least one), or `Ok(None)` if it
    /// is not defined.
    pub fn strings(&self, key: &str) -> Result<Option<Vec<String>>> {
        Ok(self
            .get(key)
            .map(|e| e.values.iter().map(Value::text).collect()))
    }

    /// The entry of `key`, marked as used.
    fn get(&self, key: &str) -> Option<&Entry> {
        let e = self.entries.get(key)?;
        self.used.borrow_mut().insert(key.to_owned());
        Some(e)
    }

    /// The one value of `key` read by `read` (`what` describes it in the error when the key
    /// has another number of values or `read` fails).
    fn one<T>(
        &self,
        key: &str,
        what: &str,
        read: impl FnOnce(&Value) -> Result<T, String>,
    ) -> Result<Option<T>> {
        let Some(e) = self.get(key) else {
            return Ok(None);
        };
        match e.values.as_slice() {
            [v] => read(v)
                .map(Some)
                .map_err(|why| self.mismatch(key, e, what, Some(why))),
            _ => Err(self.mismatch(key, e, what, None)),
        }
    }

    /// The `n` values of `key`, each read by `read`.
    fn each<T>(
        &self,
        key: &str,
        n: usize,
        what: &str,
        read: impl Fn(&Value) -> Result<T, String>,
    ) -> Result<Option<Vec<T>>> {
        let Some(e) = self.get(key) else {
            return Ok(None);
        };
        if e.values.len() != n {
            return Err(self.mismatch(key, e, what, None));
        }
        e.values
            .iter()
            .enumerate()
            .map(|(i, v)| {
                read(v).map_err(|why| {
                    let why = format!("value {} (`{}`): {why}", i + 1, v.shown());
                    self.mismatch(key, e, what, Some(why))
                })
            })
            .collect::<Result<Vec<T>>>()
            .map(Some)
    }

    /// "expected `what`, got `values`[: why]" for `key`.
    fn mismatch(&self, key: &str, e: &Entry, what: &str, why: Option<String>) -> GrError {
        let got: Vec<String> = e.values.iter().map(Value::shown).collect();
        let mut msg = format!("expected {what}, got `{}`", got.join(" "));
        if let Some(why) = why {
            msg.push_str(": ");
            msg.push_str(&why);
        }
        error(&self.files[e.file], e.line, Some(key), msg)
    }

    /// A value as a real number; `stack` holds the keys being evaluated (for expressions
    /// naming keys).
    fn eval_float(&self, v: &Value, stack: &mut Vec<String>) -> Result<f64, String> {
        match v {
            Value::Token(t) => {
                if let Some(x) = plain_float(t) {
                    return Ok(x);
                }
                let e = expr::parse(t, expr::Mode::Float).map_err(|e| not_number(t, &e))?;
                expr::eval_float(&e, &mut |name| {
                    self.symbol(name, stack, |pp, v, stack| pp.eval_float(v, stack))
                })
            }
            Value::Int(i) => Ok(*i as f64),
            Value::Float(x, _) => Ok(*x),
            Value::Str(_) => Err("a string, not a number".into()),
            Value::Bool(_) => Err("a boolean, not a number".into()),
        }
    }

    /// A value as an integer; `stack` holds the keys being evaluated.
    fn eval_int(&self, v: &Value, stack: &mut Vec<String>) -> Result<i64, String> {
        match v {
            Value::Token(t) => {
                if let Some(i) = plain_int(t)? {
                    return Ok(i);
                }
                let e = expr::parse(t, expr::Mode::Int).map_err(|e| not_number(t, &e))?;
                expr::eval_int(&e, &mut |name| {
                    self.symbol(name, stack, |pp, v, stack| pp.eval_int(v, stack))
                })
            }
            Value::Int(i) => Ok(*i),
            Value::Float(..) => Err("a float, not an integer".into()),
            Value::Str(_) => Err("a string, not an integer".into()),
            Value::Bool(_) => Err("a boolean, not an integer".into()),
        }
    }

    /// The value of the key `name` in an expression: its first value, read by `read`, as
    /// AMReX's `ParmParse` resolves the names of its `Parser` expressions.
    fn symbol<T>(
        &self,
        name: &str,
        stack: &mut Vec<String>,
        read: impl Fn(&Self, &Value, &mut Vec<String>) -> Result<T, String>,
    ) -> Result<T, String> {
        if stack.iter().any(|k| k == name) {
            return Err(format!("recursive reference to `{name}`"));
        }
        if stack.len() >= MAX_SYMBOL_DEPTH {
            return Err(format!(
                "more than {MAX_SYMBOL_DEPTH} keys deep in references to keys"
            ));
        }
        let Some(e) = self.get(name) else {
            return Err(format!(
                "`{name}` is not a number, nor a key of the file (a name in an expression stands \
                 for the value of that key)"
            ));
        };
        stack.push(name.to_owned());
        let v = &e.values[0];
        let r = read(self, v, stack);
        stack.pop();
        r.map_err(|why| format!("`{name}` = `{}` (line {}): {why}", v.shown(), e.line))
    }
}

/// "one number", "3 numbers".
fn count(n: usize, one: &str, many: &str) -> String {
    if n == 1 {
        format!("one {one}")
    } else {
        format!("{n} {many}")
    }
}

/// The reason a token is neither a number nor an expression.
fn not_number(t: &str, e: &str) -> String {
    let mut why = format!("not a number, nor an AMReX Parser expression ({e})");
    if t.contains('#') {
        why.push_str(
            "; `#` starts a comment only where a token would start (after whitespace or `=`)",
        );
    }
    why
}

/// Whether `s` is `[+-]?digits` (AMReX reads such a token as an integer directly).
fn is_plain_int(s: &str) -> bool {
    let d = s.strip_prefix(['+', '-']).unwrap_or(s);
    !d.is_empty() && d.bytes().all(|c| c.is_ascii_digit())
}

/// A token in the form `[+-]digits`, as an integer; `Ok(None)` if it is not in that form.
fn plain_int(s: &str) -> Result<Option<i64>, String> {
    if !is_plain_int(s) {
        return Ok(None);
    }
    s.parse()
        .map(Some)
        .map_err(|_| format!("`{s}` is out of the range of a 64-bit integer"))
}

/// Whether `s` is `[+-]?(digits[.digits*]|.digits)([eE][+-]?digits)?`: a number as C++
/// streams read one.
fn is_plain_float(s: &str) -> bool {
    let b = s.as_bytes();
    let mut i = usize::from(matches!(b.first(), Some(b'+' | b'-')));
    let digits = |i: &mut usize| {
        let start = *i;
        while b.get(*i).is_some_and(u8::is_ascii_digit) {
            *i += 1;
        }
        *i - start
    };
    let mut n = digits(&mut i);
    if b.get(i) == Some(&b'.') {
        i += 1;
        n += digits(&mut i);
    }
    if n == 0 {
        return false;
    }
    if matches!(b.get(i), Some(b'e' | b'E')) {
        i += 1;
        if matches!(b.get(i), Some(b'+' | b'-')) {
            i += 1;
        }
        if digits(&mut i) == 0 {
            return false;
        }
    }
    i == b.len()
}

/// A token in the form of [`is_plain_float`], or `nan`, `inf`, `-inf`, as a real number.
fn plain_float(s: &str) -> Option<f64> {
    match s {
        "nan" => Some(f64::NAN),
        "inf" => Some(f64::INFINITY),
        "-inf" => Some(f64::NEG_INFINITY),
        _ if is_plain_float(s) => s.parse().ok(),
        _ => None,
    }
}

/// A value as a boolean, as AMReX reads one.
fn to_bool(v: &Value) -> Result<bool, String> {
    match v {
        Value::Token(t) => match t.to_ascii_lowercase().as_str() {
            "true" | "t" => Ok(true),
            "false" | "f" => Ok(false),
            _ => {
                if let Some(i) = plain_int(t).ok().flatten() {
                    Ok(i != 0)
                } else if is_plain_float(t) {
                    Ok(t.parse::<f64>().is_ok_and(|x| x != 0.0))
                } else {
                    Err(
                        "a boolean is true, t, false or f (in any case) or a number, \
                         true unless 0"
                            .into(),
                    )
                }
            }
        },
        Value::Bool(b) => Ok(*b),
        Value::Int(i) => Ok(*i != 0),
        Value::Float(x, _) => Ok(*x != 0.0),
        Value::Str(_) => Err("a string, not a boolean".into()),
    }
}

/// Byte offsets to line numbers.
struct Lines {
    /// The offset of the start of each line.
    starts: Vec<usize>,
}

impl Lines {
    fn new(text: &str) -> Self {
        let starts = std::iter::once(0)
            .chain(text.match_indices('\n').map(|(i, _)| i + 1))
            .collect();
        Self { starts }
    }

    /// The 1-based line of the byte `offset`.
    fn line(&self, offset: usize) -> usize {
        self.starts.partition_point(|&s| s <= offset)
    }
}

/// Adds the keys of a TOML table, each prefixed by `prefix`.
fn flatten_toml(
    table: &toml::de::DeTable<'_>,
    prefix: &str,
    path: &Path,
    lines: &Lines,
    out: &mut BTreeMap<String, Entry>,
) -> Result<()> {
    for (k, v) in table.iter() {
        let line = lines.line(k.span().start);
        let name: &str = k.get_ref();
        let key = format!("{prefix}{name}");
        let err = |why: &str| error(path, line, Some(&key), why);
        if name.is_empty() {
            return Err(err("an empty key"));
        }
        if key == "FILE" {
            return Err(err(
                "`FILE` includes are a ParmParse feature: in TOML, write the settings of the \
                 included file here",
            ));
        }
        let values = match v.get_ref() {
            toml::de::DeValue::Table(t) => {
                flatten_toml(t, &format!("{key}."), path, lines, out)?;
                continue;
            }
            toml::de::DeValue::Array(a) => {
                if a.is_empty() {
                    return Err(err("an empty array: a key needs at least one value"));
                }
                a.iter()
                    .enumerate()
                    .map(|(i, x)| {
                        toml_scalar(x.get_ref()).map_err(|why| {
                            let line = lines.line(x.span().start);
                            error(path, line, Some(&key), format!("element {}: {why}", i + 1))
                        })
                    })
                    .collect::<Result<Vec<_>>>()?
            }
            x => vec![toml_scalar(x).map_err(|why| err(&why))?],
        };
        if let Some(old) = out.get(&key) {
            return Err(err(&format!("defined twice (first on line {})", old.line)));
        }
        out.insert(
            key,
            Entry {
                values,
                line,
                file: 0,
            },
        );
    }
    Ok(())
}

/// A TOML value that is not an array or a table.
fn toml_scalar(v: &toml::de::DeValue<'_>) -> Result<Value, String> {
    use toml::de::DeValue;
    match v {
        DeValue::String(s) => Ok(Value::Str(s.to_string())),
        DeValue::Integer(i) => i64::from_str_radix(i.as_str(), i.radix())
            .map(Value::Int)
            .map_err(|_| format!("the integer {i} is out of the range of a 64-bit integer")),
        DeValue::Float(f) => f
            .as_str()
            .parse()
            .map(|x| Value::Float(x, f.as_str().to_owned()))
            .map_err(|_| format!("cannot read the float `{f}`")),
        DeValue::Boolean(b) => Ok(Value::Bool(*b)),
        DeValue::Datetime(_) => Err("dates and times are not parameter values".into()),
        DeValue::Array(_) => Err("an array in an array (values are strings, numbers, \
                                   booleans or arrays of these)"
            .into()),
        DeValue::Table(_) => Err("a table in an array (values are strings, numbers, \
                                   booleans or arrays of these)"
            .into()),
    }
}

/// The definitions read so far, from the file and its includes.
#[derive(Default)]
struct Builder {
    files: Vec<PathBuf>,
    entries: BTreeMap<String, Entry>,
    /// The files being read, outermost first (canonical paths where they exist), for
    /// include cycles.
    stack: Vec<PathBuf>,
}

/// A line of the text kept after the `#if AMREX_SPACEDIM` lines: its number in the file.
struct Kept {
    text: String,
    /// The 1-based line in the file of each kept line.
    line_of: Vec<usize>,
}

impl Kept {
    /// The line in the file of the kept line `i` (0-based).
    fn line(&self, i: usize) -> usize {
        match self.line_of.get(i) {
            Some(&l) => l,
            None => self.line_of.last().map_or(1, |l| l + 1),
        }
    }
}

/// A token of the ParmParse lexer.
#[derive(Debug, PartialEq)]
enum Tok<'a> {
    /// `=`.
    Eq,
    /// A name: it may start a definition.
    Name(&'a str),
    /// Any other token.
    Value(&'a str),
    /// The end of the text.
    Eof,
}

/// A token with where it is.
struct Lexed<'a> {
    tok: Tok<'a>,
    /// The line breaks before it that are not continued with `\`.
    breaks: usize,
    /// The kept line (0-based) it starts on.
    line: usize,
}

/// The lexer of `AMReX_ParmParse.cpp` (`eat_garbage`, `getToken`).
struct Lexer<'a> {
    text: &'a str,
    pos: usize,
    /// The kept line (0-based) at `pos`.
    line: usize,
}

impl<'a> Lexer<'a> {
    fn byte(&self, i: usize) -> Option<u8> {
        self.text.as_bytes().get(i).copied()
    }

    /// Skips whitespace, comments and ` \` line continuations; returns the line breaks
    /// skipped that were not continuations.
    fn skip(&mut self) -> usize {
        let mut breaks = 0;
        while let Some(c) = self.byte(self.pos) {
            match c {
                b'#' => {
                    while self.byte(self.pos).is_some_and(|c| c != b'\n') {
                        self.pos += 1;
                    }
                }
                b'\n' => {
                    breaks += 1;
                    self.line += 1;
                    self.pos += 1;
                }
                c if is_space(c) => self.pos += 1,
                b'\\' => match (self.byte(self.pos + 1), self.byte(self.pos + 2)) {
                    (Some(b'\n'), _) => {
                        self.pos += 2;
                        self.line += 1;
                    }
                    (Some(b'\r'), Some(b'\n')) => {
                        self.pos += 3;
                        self.line += 1;
                    }
                    (Some(b'\r'), _) => self.pos += 2,
                    _ => break,
                },
                _ => break,
            }
        }
        breaks
    }

    /// Moves on to the next whitespace or `=`.
    fn skip_token(&mut self) {
        while self
            .byte(self.pos)
            .is_some_and(|c| !is_space(c) && c != b'=')
        {
            self.pos += 1;
        }
    }

    /// The next token; an error (kept line, message) for an unterminated quote or `(`.
    fn next(&mut self) -> Result<Lexed<'a>, (usize, String)> {
        let breaks = self.skip();
        let line = self.line;
        let start = self.pos;
        let lexed = |tok| Lexed { tok, breaks, line };
        let Some(c) = self.byte(start) else {
            return Ok(lexed(Tok::Eof));
        };
        match c {
            b'=' => {
                self.pos += 1;
                Ok(lexed(Tok::Eq))
            }
            b'"' => {
                let rest = &self.text[start + 1..];
                let Some(len) = rest.find('"') else {
                    return Err((line, "a quoted string with no closing `\"`".into()));
                };
                let s = &rest[..len];
                self.line += s.matches('\n').count();
                self.pos = start + 1 + len + 1;
                Ok(lexed(Tok::Value(s)))
            }
            b'(' => {
                let mut depth = 0usize;
                for (i, c) in self.text[start..].bytes().enumerate() {
                    match c {
                        b'(' => depth += 1,
                        b')' => {
                            depth -= 1;
                            if depth == 0 {
                                let s = &self.text[start..=start + i];
                                self.line += s.matches('\n').count();
                                self.pos = start + i + 1;
                                return Ok(lexed(Tok::Value(s)));
                            }
                        }
                        _ => {}
                    }
                }
                Err((line, "a `(` with no matching `)`".into()))
            }
            c if c.is_ascii_alphabetic() => {
                self.pos += 1;
                while self.byte(self.pos).is_some_and(|c| {
                    c.is_ascii_alphanumeric()
                        || matches!(c, b'_' | b'.' | b'[' | b']' | b'+' | b'-')
                }) {
                    self.pos += 1;
                }
                match self.byte(self.pos) {
                    Some(c) if !is_space(c) && c != b'=' => {
                        self.skip_token();
                        Ok(lexed(Tok::Value(&self.text[start..self.pos])))
                    }
                    _ => Ok(lexed(Tok::Name(&self.text[start..self.pos]))),
                }
            }
            _ => {
                self.skip_token();
                Ok(lexed(Tok::Value(&self.text[start..self.pos])))
            }
        }
    }
}

/// A value of the definition being read.
struct Pending<'a> {
    text: &'a str,
    breaks: usize,
    line: usize,
}

/// `s` without its leading whitespace.
fn skip_space(s: &str) -> &str {
    s.trim_start_matches(|c: char| c.is_ascii() && is_space(c as u8))
}

/// The condition of an `#if` / `#elif` line: `\s+\(?\s*AMREX_SPACEDIM\s*op\s*[1-3]\s*\)?\s*`
/// after the directive; `None` if the line is not of that form (it is then a comment).
fn spacedim_condition(rest: &str) -> Option<bool> {
    let t = skip_space;
    if !rest.bytes().next().is_some_and(is_space) {
        return None;
    }
    let s = t(rest);
    let s = t(s.strip_prefix('(').unwrap_or(s));
    let s = t(s.strip_prefix("AMREX_SPACEDIM")?);
    let (op, s) = ["==", ">=", "<=", ">", "<"]
        .iter()
        .find_map(|op| s.strip_prefix(op).map(|r| (*op, r)))?;
    let s = t(s);
    let d = match s.as_bytes().first()? {
        c @ b'1'..=b'3' => u32::from(c - b'0'),
        _ => return None,
    };
    let s = t(&s[1..]);
    let s = t(s.strip_prefix(')').unwrap_or(s));
    if !s.is_empty() {
        return None;
    }
    Some(match op {
        "==" => SPACEDIM == d,
        ">=" => SPACEDIM >= d,
        "<=" => SPACEDIM <= d,
        ">" => SPACEDIM > d,
        _ => SPACEDIM < d,
    })
}

/// A preprocessor line of the AMReX `#if AMREX_SPACEDIM` form.
enum Directive {
    If(bool),
    Elif(bool),
    Else,
    Endif,
}

/// The directive on a line, if it is one.
fn directive(line: &str) -> Option<Directive> {
    let s = skip_space(line).strip_prefix('#')?;
    let s = skip_space(s);
    if let Some(r) = s.strip_prefix("elif") {
        return spacedim_condition(r).map(Directive::Elif);
    }
    if let Some(r) = s.strip_prefix("if") {
        return spacedim_condition(r).map(Directive::If);
    }
    match s.trim_end_matches(|c: char| c.is_ascii() && is_space(c as u8)) {
        "else" => Some(Directive::Else),
        "endif" => Some(Directive::Endif),
        _ => None,
    }
}

/// The lines of `text` that the `#if AMREX_SPACEDIM` lines keep, as `read_file` of
/// `AMReX_ParmParse.cpp` keeps them.
fn preprocess(text: &str, path: &Path) -> Result<Kept> {
    let mut kept = Kept {
        text: String::with_capacity(text.len() + 1),
        line_of: Vec::new(),
    };
    // Each open `#if`: (its line, whether its current branch is kept, whether a branch was
    // taken).
    let mut open: Vec<(usize, bool, bool)> = Vec::new();
    for (i, line) in text.split('\n').enumerate() {
        let n = i + 1;
        let unmatched = |what: &str| error(path, n, None, format!("`#{what}` without `#if`"));
        match directive(line) {
            Some(Directive::If(r)) => open.push((n, r, r)),
            Some(Directive::Elif(r)) => {
                let top = open.last_mut().ok_or_else(|| unmatched("elif"))?;
                if top.2 {
                    top.1 = false;
                } else {
                    top.1 = r;
                    top.2 = r;
                }
            }
            Some(Directive::Else) => {
                let top = open.last_mut().ok_or_else(|| unmatched("else"))?;
                top.1 = !top.2;
            }
            Some(Directive::Endif) => {
                open.pop().ok_or_else(|| unmatched("endif"))?;
            }
            None => {
                if open.iter().any(|o| !o.1) {
                    continue;
                }
                if line.trim_start().starts_with('&') {
                    return Err(error(
                        path,
                        n,
                        None,
                        "a Fortran namelist (a line that starts with `&`) is not supported",
                    ));
                }
                kept.text.push_str(line);
                kept.text.push('\n');
                kept.line_of.push(n);
            }
        }
    }
    if let Some(&(n, ..)) = open.last() {
        return Err(error(path, n, None, "`#if` without `#endif`"));
    }
    Ok(kept)
}

impl Builder {
    /// Reads the definitions of one file (the top one or an include).
    fn file(&mut self, text: &str, path: &Path) -> Result<()> {
        if self.stack.len() >= MAX_INCLUDE_DEPTH {
            return Err(error(
                path,
                0,
                None,
                format!("more than {MAX_INCLUDE_DEPTH} nested `FILE =` includes"),
            ));
        }
        let file = self.files.len();
        self.files.push(path.to_path_buf());
        self.stack
            .push(std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf()));
        let r = self.definitions(text, path, file);
        self.stack.pop();
        r
    }

    /// `bldTable` of `AMReX_ParmParse.cpp`: the definitions of a file's text.
    fn definitions(&mut self, text: &str, path: &Path, file: usize) -> Result<()> {
        let kept = preprocess(text, path)?;
        let mut lexer = Lexer {
            text: &kept.text,
            pos: 0,
            line: 0,
        };
        let mut name: Option<(&str, usize)> = None;
        let mut values: Vec<Pending<'_>> = Vec::new();
        loop {
            let t = lexer
                .next()
                .map_err(|(l, why)| error(path, kept.line(l), None, why))?;
            match t.tok {
                Tok::Eof => {
                    if let Some((key, line)) = name {
                        self.define(key, line, &values, &kept, path, file)?;
                    }
                    return Ok(());
                }
                Tok::Eq => {
                    let Some((key, line)) = name else {
                        return Err(error(
                            path,
                            kept.line(t.line),
                            None,
                            "a `=` with no key before it",
                        ));
                    };
                    // The token before `=` is the key of the next definition.
                    if let Some(next) = values.pop() {
                        self.define(key, line, &values, &kept, path, file)?;
                        values.clear();
                        name = Some((next.text, next.line));
                    }
                }
                Tok::Name(s) if name.is_none() => name = Some((s, t.line)),
                Tok::Name(s) | Tok::Value(s) => {
                    if name.is_none() {
                        return Err(error(
                            path,
                            kept.line(t.line),
                            None,
                            format!(
                                "the value `{s}` with no key (a definition is \
                                 `key = value ...`, and a key starts with a letter)"
                            ),
                        ));
                    }
                    values.push(Pending {
                        text: s,
                        breaks: t.breaks,
                        line: t.line,
                    });
                }
            }
        }
    }

    /// `addDefn`: stores a definition, or reads the file of `FILE = name`.
    fn define(
        &mut self,
        key: &str,
        key_line: usize,
        values: &[Pending<'_>],
        kept: &Kept,
        path: &Path,
        file: usize,
    ) -> Result<()> {
        let line = kept.line(key_line);
        let err = |l: usize, why: String| error(path, l, Some(key), why);
        if values.is_empty() {
            return Err(err(
                line,
                "no values (a definition is `key = value ...`, its values on the line of its \
                 `=`)"
                    .into(),
            ));
        }
        if let Some(v) = values.iter().find(|v| v.breaks > 0) {
            let texts: Vec<&str> = values.iter().map(|v| v.text).collect();
            return Err(err(
                kept.line(v.line),
                format!(
                    "the values `{}` of the definition on line {line} run onto line {}: end a \
                     line with ` \\` to continue it (or is a `key =` missing?)",
                    texts.join(" "),
                    kept.line(v.line),
                ),
            ));
        }
        if key == "FILE" {
            let [name] = values else {
                return Err(err(
                    line,
                    format!("`FILE =` takes one file name, got {} values", values.len()),
                ));
            };
            return self.include(name.text, line, path);
        }
        self.entries.insert(
            key.to_owned(),
            Entry {
                values: values
                    .iter()
                    .map(|v| Value::Token(v.text.to_owned()))
                    .collect(),
                line,
                file,
            },
        );
        Ok(())
    }

    /// Reads the file `name` of a `FILE = name` on `line` of `path`.
    fn include(&mut self, name: &str, line: usize, path: &Path) -> Result<()> {
        let target = match path.parent() {
            Some(dir) => dir.join(name),
            None => PathBuf::from(name),
        };
        let err = |why: String| error(path, line, Some("FILE"), why);
        let canonical = std::fs::canonicalize(&target).map_err(|e| {
            err(format!(
                "cannot read the included file `{}`: {e}",
                target.display()
            ))
        })?;
        if self.stack.contains(&canonical) {
            let chain: Vec<String> = self
                .stack
                .iter()
                .chain([&canonical])
                .map(|p| p.display().to_string())
                .collect();
            return Err(err(format!(
                "the include of `{name}` makes a cycle: {}",
                chain.join(" -> ")
            )));
        }
        let text = std::fs::read(&target)
            .map_err(|e| e.to_string())
            .and_then(|b| String::from_utf8(b).map_err(|_| "not UTF-8 text".to_owned()))
            .map_err(|e| {
                err(format!(
                    "cannot read the included file `{}`: {e}",
                    target.display()
                ))
            })?;
        self.file(&text, &target)
    }
}

mod expr;

#[cfg(test)]
mod tests {
    use super::*;

    fn pp(text: &str) -> ParmParse {
        match ParmParse::parse(text, Path::new("test.txt")) {
            Ok(p) => p,
            Err(e) => panic!("{e}"),
        }
    }

    fn parse_err(text: &str) -> String {
        match ParmParse::parse(text, Path::new("test.txt")) {
            Ok(p) => panic!("parsed: {p:?}"),
            Err(e) => e.to_string(),
        }
    }

    fn strs(p: &ParmParse, key: &str) -> Vec<String> {
        p.strings(key).unwrap().unwrap()
    }

    /// A fresh directory under the system temporary directory.
    fn temp_dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("gr-parmparse-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn comments_and_whitespace() {
        let p = pp("# a comment\n  a = 1   # trailing comment\n\n\tb=2 3#x\nc = 4 #\n");
        assert_eq!(strs(&p, "a"), ["1"]);
        // `#` inside a token is an ordinary character, as in AMReX.
        assert_eq!(strs(&p, "b"), ["2", "3#x"]);
        assert_eq!(strs(&p, "c"), ["4"]);
        assert_eq!(p.line("a"), Some(2));
        assert_eq!(p.line("b"), Some(4));
        assert_eq!(p.keys().collect::<Vec<_>>(), ["a", "b", "c"]);
        let e = p.int("b").unwrap_err().to_string();
        assert!(
            e.contains("test.txt:4: b: expected one integer, got `2 3#x`"),
            "{e}"
        );
        let e = p.ints("b", 2).unwrap_err().to_string();
        assert!(
            e.contains("value 2 (`3#x`)") && e.contains("comment"),
            "{e}"
        );
    }

    #[test]
    fn several_definitions_per_line() {
        let p = pp("a = 1 2 b = 3 c=x d= \"y z\"\n");
        assert_eq!(strs(&p, "a"), ["1", "2"]);
        assert_eq!(strs(&p, "b"), ["3"]);
        assert_eq!(strs(&p, "c"), ["x"]);
        assert_eq!(strs(&p, "d"), ["y z"]);
        assert_eq!(p.line("d"), Some(1));
    }

    #[test]
    fn quoted_strings_and_parentheses() {
        let p = pp(concat!(
            "title = \"Double Wammy\"   # a string with spaces\n",
            "test = apple \"boy blue\" 10 20\n",
            "multi = \"two\nlines\" x = \"a = b # c\"\n",
            "box = ((0,0) (5,5))\n",
            "empty = \"\"\n",
            "after = 1\n",
        ));
        assert_eq!(p.string("title").unwrap().unwrap(), "Double Wammy");
        assert_eq!(strs(&p, "test"), ["apple", "boy blue", "10", "20"]);
        assert_eq!(strs(&p, "multi"), ["two\nlines"]);
        assert_eq!(strs(&p, "x"), ["a = b # c"]);
        assert_eq!(p.line("x"), Some(4));
        assert_eq!(strs(&p, "box"), ["((0,0) (5,5))"]);
        assert_eq!(strs(&p, "empty"), [""]);
        assert_eq!(p.line("after"), Some(7));
        let e = p.string("test").unwrap_err().to_string();
        assert!(
            e.contains("test: expected one value, got `apple \"boy blue\" 10 20`"),
            "{e}"
        );
    }

    #[test]
    fn line_continuation() {
        let p = pp("big = 1 2 3 \\\n   4 5\nnext = 6\n");
        assert_eq!(p.ints("big", 5).unwrap().unwrap(), [1, 2, 3, 4, 5]);
        assert_eq!(p.line("next"), Some(3));
        // Without ` \`, values on the next line are an error (a missing `key =`).
        let e = parse_err("a = 1\ngarbage\nb = 2\n");
        assert!(
            e.starts_with("test.txt:2: a: the values `1 garbage`"),
            "{e}"
        );
        let e = parse_err("a = 1\nb = 2\nstray\n");
        assert!(e.starts_with("test.txt:3: b:"), "{e}");
        let e = parse_err("a =\n 1\n");
        assert!(e.starts_with("test.txt:2: a:"), "{e}");
    }

    #[test]
    fn redefinition_last_wins() {
        let p = pp("a = 1\nb = 2\na = 3 4\n");
        assert_eq!(p.ints("a", 2).unwrap().unwrap(), [3, 4]);
        assert_eq!(p.line("a"), Some(3));
    }

    #[test]
    fn booleans() {
        let p = pp("a = true b = FALSE c = T d = f e = 1 g = 0 h = 0.0 i = 2.5 j = yes k = 1 2\n");
        let b = |k: &str| p.bool(k).unwrap().unwrap();
        assert!(b("a") && !b("b") && b("c") && !b("d") && b("e") && !b("g") && !b("h") && b("i"));
        let e = p.bool("j").unwrap_err().to_string();
        assert!(e.contains("j: expected one boolean, got `yes`"), "{e}");
        assert!(p.bool("k").is_err());
        assert_eq!(p.bool("missing").unwrap(), None);
    }

    #[test]
    fn numbers() {
        let p = pp(concat!(
            "a = 0. b = 1e-4 c = .5 d = -2 e = +3.5E2 f = 8 g = nan h = inf i = -inf\n",
            "j = 1e3 k = 123. l = 2.0 m = 1.5e1 n = 1.0d3 o = 1e p = 0x10 q = 1.55e1\n",
            "r = 99999999999999999999\n",
        ));
        let f = |k: &str| p.f64(k).unwrap().unwrap();
        assert_eq!(f("a"), 0.0);
        assert_eq!(f("b"), 1e-4);
        assert_eq!(f("c"), 0.5);
        assert_eq!(f("d"), -2.0);
        assert_eq!(f("e"), 350.0);
        assert_eq!(f("f"), 8.0);
        assert!(f("g").is_nan());
        assert_eq!(f("h"), f64::INFINITY);
        assert_eq!(f("i"), f64::NEG_INFINITY);
        let i = |k: &str| p.int(k).unwrap().unwrap();
        assert_eq!(i("d"), -2);
        assert_eq!(i("f"), 8);
        // Integers as AMReX's IParser reads them.
        assert_eq!(i("j"), 1000);
        assert_eq!(i("k"), 123);
        assert_eq!(i("m"), 15);
        assert_eq!(i("a"), 0); // `0.` is an integer for AMReX's IParser, as `123.`
        assert_eq!(i("e"), 350);
        for k in ["b", "c", "l", "q"] {
            let e = p.int(k).unwrap_err().to_string();
            assert!(e.contains("is not an integer"), "{k}: {e}");
        }
        for k in ["n", "o", "p"] {
            let e = p.f64(k).unwrap_err().to_string();
            assert!(
                e.contains(&format!("{k}: expected one number, got `")),
                "{k}: {e}"
            );
            assert!(p.int(k).is_err());
        }
        let e = p.int("r").unwrap_err().to_string();
        assert!(e.contains("out of the range"), "{e}");
        assert_eq!(p.f64s("f", 1).unwrap().unwrap(), [8.0]);
    }

    #[test]
    fn counts() {
        let p = pp("N_full = 32 32\nv = 1 2 3\n");
        let e = p.int("N_full").unwrap_err().to_string();
        assert_eq!(e, "test.txt:1: N_full: expected one integer, got `32 32`");
        assert_eq!(p.f64s("v", 3).unwrap().unwrap(), [1.0, 2.0, 3.0]);
        let e = p.f64s("v", 2).unwrap_err().to_string();
        assert_eq!(e, "test.txt:2: v: expected 2 numbers, got `1 2 3`");
        assert_eq!(p.f64s("missing", 2).unwrap(), None);
        assert_eq!(p.int("missing").unwrap(), None);
        assert_eq!(p.strings("missing").unwrap(), None);
    }

    #[test]
    fn expressions() {
        let p = pp(concat!(
            "n_cell = 128\n",
            "amr.n_cell = n_cell*2 8 16**2\n",
            "dx = \"1.0 / n_cell\"\n",
            "e1 = -2**2 e2 = 2^3^2 e3 = 7/2 e4 = -7//2 e5 = (1+2)*3\n",
            "e6 = sqrt(16)+max(1,2) e7 = if(n_cell>100,1,2) e8 = 2**-1\n",
            "e9 = 1//comment e10 = 1'000 e11 = erf(1) e12 = \"a=1\" e13 = x;y\n",
            "r1 = r2+1 r2 = r1 u = 3*nope\n",
        ));
        assert_eq!(p.ints("amr.n_cell", 3).unwrap().unwrap(), [256, 8, 256]);
        assert_eq!(p.f64("dx").unwrap().unwrap(), 1.0 / 128.0);
        assert_eq!(p.int("e1").unwrap().unwrap(), -4);
        assert_eq!(p.int("e2").unwrap().unwrap(), 512);
        assert_eq!(p.int("e3").unwrap().unwrap(), 3);
        assert_eq!(p.f64("e3").unwrap().unwrap(), 3.5);
        assert_eq!(p.int("e4").unwrap().unwrap(), -4);
        // `(1+2)` is one token and `*3` another, as AMReX's lexer splits them.
        assert!(p.int("e5").is_err());
        assert_eq!(p.f64("e6").unwrap().unwrap(), 6.0);
        assert_eq!(p.int("e7").unwrap().unwrap(), 1);
        assert_eq!(p.f64("e8").unwrap().unwrap(), 0.5);
        assert_eq!(p.int("e8").unwrap().unwrap(), 0);
        assert_eq!(p.f64("e9").unwrap().unwrap(), 1.0);
        assert_eq!(p.int("e10").unwrap().unwrap(), 1000);
        let e = p.f64("e11").unwrap_err().to_string();
        assert!(e.contains("`erf` is not supported"), "{e}");
        let e = p.f64("e13").unwrap_err().to_string();
        assert!(e.contains("not supported"), "{e}");
        let e = p.f64("e12").unwrap_err().to_string();
        assert!(e.contains("assignments"), "{e}");
        let e = p.int("r1").unwrap_err().to_string();
        assert!(e.contains("recursive reference to `r1`"), "{e}");
        let e = p.f64("u").unwrap_err().to_string();
        assert!(e.contains("`nope` is not a number, nor a key"), "{e}");
        // Keys named in expressions count as used.
        assert!(!p.unused().contains(&"n_cell".to_owned()));
        // Deep nesting is an error, not a stack overflow.
        let deep = format!("x = \"{}1{}\"\n", "(".repeat(10_000), ")".repeat(10_000));
        assert!(pp(&deep).f64("x").is_err());
        let deep = format!("x = \"{}1\"\n", "-".repeat(10_000));
        assert!(pp(&deep).int("x").is_err());
    }

    #[test]
    fn syntax_errors() {
        let e = parse_err("a = 1\n= 2\n");
        // `a = 1 = 2`: the `1` becomes a key, `a` has no values.
        assert!(e.starts_with("test.txt:1: a: no values"), "{e}");
        let e = parse_err("\n= 2\n");
        assert_eq!(e, "test.txt:2: a `=` with no key before it");
        let e = parse_err("a = 1\nb = \"open\nc = 3\n");
        assert_eq!(e, "test.txt:2: a quoted string with no closing `\"`");
        let e = parse_err("a = (1 2\n");
        assert_eq!(e, "test.txt:1: a `(` with no matching `)`");
        let e = parse_err("a = 1\nb =\nc = 2\n");
        assert!(e.starts_with("test.txt:2: b: no values"), "{e}");
        let e = parse_err("a = 1\nb =");
        assert!(e.starts_with("test.txt:2: b: no values"), "{e}");
        let e = parse_err("3 = 4\n");
        assert!(
            e.starts_with("test.txt:1: the value `3` with no key"),
            "{e}"
        );
        let e = parse_err("a = 1\n&namelist x = 1 /\n");
        assert!(e.starts_with("test.txt:2: a Fortran namelist"), "{e}");
        let e = parse_err("FILE = a b\n");
        assert!(
            e.starts_with("test.txt:1: FILE: `FILE =` takes one file name"),
            "{e}"
        );
        // Empty and comment-only files are fine.
        assert_eq!(pp("").keys().count(), 0);
        assert_eq!(pp("# nothing\n\n").keys().count(), 0);
    }

    #[test]
    fn spacedim_preprocessing() {
        let p = pp(concat!(
            "#if (AMREX_SPACEDIM == 1)\n",
            "n_cell = 256\n",
            "#elif (AMREX_SPACEDIM == 2)\n",
            "n_cell = 128 128\n",
            "#else\n",
            "n_cell = 64 64 64\n",
            "#endif\n",
            "#if AMREX_SPACEDIM >= 2\n",
            "t = 0.5\n",
            "#else\n",
            "t = 1.5\n",
            "#endif\n",
            "#if FOO\n",
            "u = 1\n",
        ));
        assert_eq!(p.ints("n_cell", 3).unwrap().unwrap(), [64, 64, 64]);
        assert_eq!(p.line("n_cell"), Some(6));
        assert_eq!(p.f64("t").unwrap().unwrap(), 0.5);
        assert_eq!(p.line("t"), Some(9));
        assert_eq!(p.line("u"), Some(14));
        assert!(parse_err("#endif\n").starts_with("test.txt:1: `#endif` without `#if`"));
        assert!(parse_err("a = 1\n#if AMREX_SPACEDIM < 3\n").starts_with("test.txt:2: `#if`"));
    }

    #[test]
    fn includes() {
        let d = temp_dir("include");
        std::fs::create_dir_all(d.join("sub")).unwrap();
        std::fs::write(
            d.join("sub/common.txt"),
            "a = 1\nb = 2\nFILE = deeper.txt\n",
        )
        .unwrap();
        std::fs::write(d.join("sub/deeper.txt"), "\nc = 3\n").unwrap();
        std::fs::write(d.join("main.txt"), "a = 0\nFILE = sub/common.txt\nb = 20\n").unwrap();
        let p = ParmParse::read(&d.join("main.txt")).unwrap();
        assert_eq!(p.int("a").unwrap(), Some(1)); // the include overrides what came before
        assert_eq!(p.int("b").unwrap(), Some(20)); // and is overridden by what follows
        assert_eq!(p.int("c").unwrap(), Some(3));
        assert_eq!(p.line("c"), Some(2));
        assert_eq!(
            p.file("c"),
            Some(d.join("sub").join("deeper.txt").as_path())
        );
        assert_eq!(p.path(), d.join("main.txt"));
        assert!(!p.contains("FILE"));
        // An error in an included file names that file.
        std::fs::write(d.join("sub/deeper.txt"), "c = 1 2\n").unwrap();
        let p = ParmParse::read(&d.join("main.txt")).unwrap();
        let e = p.int("c").unwrap_err().to_string();
        assert!(e.contains("deeper.txt:1: c: expected one integer"), "{e}");
        // A missing include.
        std::fs::write(d.join("bad.txt"), "x = 1\nFILE = nowhere.txt\n").unwrap();
        let e = ParmParse::read(&d.join("bad.txt")).unwrap_err().to_string();
        assert!(
            e.contains("bad.txt:2: FILE: cannot read the included file"),
            "{e}"
        );
        // A cycle.
        std::fs::write(d.join("loop1.txt"), "FILE = loop2.txt\n").unwrap();
        std::fs::write(d.join("loop2.txt"), "y = 1\nFILE = loop1.txt\n").unwrap();
        let e = ParmParse::read(&d.join("loop1.txt"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("loop2.txt:2: FILE:") && e.contains("cycle"),
            "{e}"
        );
        // A missing file.
        assert!(ParmParse::read(&d.join("absent.txt")).is_err());
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn unused_keys() {
        let p = pp("a = 1 b = 2 c = x d = true e = 3\n");
        assert_eq!(p.unused(), ["a", "b", "c", "d", "e"]);
        p.int("a").unwrap();
        assert!(p.contains("b"));
        p.string("c").unwrap();
        let _ = p.ints("e", 2); // a failed query still marks the key
        assert!(!p.contains("zz"));
        assert_eq!(p.line("d"), Some(1));
        assert_eq!(p.unused(), ["d"]);
    }

    #[test]
    fn toml_form() {
        let text = concat!(
            "N_full = 32\n",
            "offsetA = [-2, 0, 0]\n",
            "vars = [\"chi\", \"lapse\"]\n",
            "dt = 0.25\n",
            "flag = true\n",
            "small = 1e-4\n",
            "run.check_int = 0\n",
            "[amr]\n",
            "plot_int = 8\n",
            "inner = { x = 1.5 }\n",
        );
        let p = ParmParse::parse_toml(text, Path::new("p.toml")).unwrap();
        assert_eq!(p.int("N_full").unwrap(), Some(32));
        assert_eq!(p.f64("N_full").unwrap(), Some(32.0));
        assert_eq!(p.ints("offsetA", 3).unwrap().unwrap(), [-2, 0, 0]);
        assert_eq!(strs(&p, "vars"), ["chi", "lapse"]);
        assert_eq!(p.f64("dt").unwrap(), Some(0.25));
        assert_eq!(p.bool("flag").unwrap(), Some(true));
        assert_eq!(p.f64("small").unwrap(), Some(1e-4));
        assert_eq!(p.int("amr.plot_int").unwrap(), Some(8));
        assert_eq!(p.int("run.check_int").unwrap(), Some(0));
        assert_eq!(p.f64("amr.inner.x").unwrap(), Some(1.5));
        assert_eq!(p.line("amr.plot_int"), Some(9));
        assert_eq!(p.line("offsetA"), Some(2));
        assert_eq!(p.string("dt").unwrap().unwrap(), "0.25");
        assert_eq!(p.bool("N_full").unwrap(), Some(true));
        let e = p.int("dt").unwrap_err().to_string();
        assert_eq!(
            e,
            "p.toml:4: dt: expected one integer, got `0.25`: a float, not an integer"
        );
        let e = p.f64("vars").unwrap_err().to_string();
        assert!(
            e.contains("vars: expected one number, got `\"chi\" \"lapse\"`"),
            "{e}"
        );
        let e = p.f64s("vars", 2).unwrap_err().to_string();
        assert!(e.contains("a string, not a number"), "{e}");
        assert!(p.unused().is_empty());

        let bad = |t: &str| {
            ParmParse::parse_toml(t, Path::new("p.toml"))
                .unwrap_err()
                .to_string()
        };
        let e = bad("a = 1\nb = [[1], [2]]\n");
        assert!(
            e.starts_with("p.toml:2: b: element 1: an array in an array"),
            "{e}"
        );
        let e = bad("a = 1\nb = []\n");
        assert!(e.starts_with("p.toml:2: b: an empty array"), "{e}");
        let e = bad("a = 1\nb = 1979-05-27\n");
        assert!(e.starts_with("p.toml:2: b: dates"), "{e}");
        let e = bad("a = 1\nb = = 2\n");
        assert!(e.starts_with("p.toml:2: TOML: "), "{e}");
        let e = bad("a = 1\na = 2\n");
        assert!(e.starts_with("p.toml:2: TOML: "), "{e}");
        let e = bad("\"amr.x\" = 1\n[amr]\nx = 2\n");
        assert!(e.contains("amr.x: defined twice"), "{e}");
        let e = bad("FILE = \"x.txt\"\n");
        assert!(e.starts_with("p.toml:1: FILE:"), "{e}");
        let e = bad("a = 99999999999999999999\n");
        assert!(e.contains("a:") || e.contains("TOML"), "{e}");
    }

    #[test]
    fn no_panics_on_odd_input() {
        let inputs = [
            "=",
            "==",
            "a",
            "a b",
            "\"",
            "(",
            ")",
            "\\",
            "a = \\",
            "a = 1 \\",
            "#",
            "a = #",
            "a = \"x\"y",
            "a=b=c",
            "a = = 3",
            "é = 1",
            "a = é",
            "a = 1\r\nb = 2\r\n",
            "x = ((((",
            "FILE",
            "FILE =",
            "#if AMREX_SPACEDIM == 3\n#elif\n#endif",
            "a = 1 \\\r\n 2",
            "\u{0}",
            "a = \"\n\n\n",
            "a = ()",
            "a = (()",
        ];
        for t in inputs {
            if let Ok(p) = ParmParse::parse(t, Path::new("odd.txt")) {
                for k in p.keys() {
                    let _ = p.f64(k);
                    let _ = p.int(k);
                    let _ = p.bool(k);
                    let _ = p.ints(k, 2);
                }
            }
        }
        let p = pp("a = 1\r\nb = 2 \\\r\n 3\r\n");
        assert_eq!(p.int("a").unwrap(), Some(1));
        assert_eq!(p.ints("b", 2).unwrap().unwrap(), [2, 3]);
        for t in [
            "1+",
            "()",
            "sqrt",
            "sqrt(1,2)",
            "min(1)",
            "1 2",
            ".",
            "'",
            "1e",
            "if(1,2)",
        ] {
            let p = pp(&format!("x = \"{t}\"\n"));
            assert!(p.f64("x").is_err(), "{t}");
            assert!(p.int("x").is_err(), "{t}");
        }
    }
}
