//! Expansion of checked tensor equations into the scalar DAG: every component of every
//! intermediate and output, with Einstein sums unrolled, symmetric storage respected and
//! indices moved with the declared metric.

use std::collections::HashMap;
use std::rc::Rc;

use proc_macro2::Span;
use syn::{Error, Result};

use crate::ast::{Dissipation, Expr, FieldDecl, FnDef, Idx, KernelDef, Pos, Stmt, Target};
use crate::check::{self, key, FreeMap, Scope, SymKind};
use crate::dag::{Dag, Op, N};

/// The 1-D stencil of a first-derivative slot (`gr_core::D1Kind`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum D1Kind {
    /// The centred first derivative of the kernel's order.
    Centred,
    /// The one-sided derivative biased to +axis (advection where v^k > 0).
    Upwind,
    /// The one-sided derivative biased to −axis (advection where v^k ≤ 0).
    Downwind,
    /// The Kreiss–Oliger dissipation operator along the axis.
    Dissipation,
}
use crate::functions::{self, F};
use crate::geometry::{self, Conformal, GammaSource, Table};

/// The digits (1..3) of component `k` (row-major) of a rank-`rank` tensor: `""` for a
/// scalar, `"2"`, `"13"`, ...
fn comp_suffix(rank: usize, k: usize) -> String {
    let mut digits = vec![0; rank];
    let mut kk = k;
    for d in digits.iter_mut().rev() {
        *d = kk % 3 + 1;
        kk /= 3;
    }
    digits.iter().map(|d| d.to_string()).collect()
}

/// A kernel after the front end (parse, check, expand): the DAG with its fields and
/// derivative slots, and the output components in order.
pub struct Expansion {
    /// The expander's state: the DAG, the fields, the derivative slots, the Γ sources.
    pub ex: Expander,
    /// The output components: name (`Ham`, `Mom1`, ...) and node.
    pub outputs: Vec<(String, N)>,
}

/// Checks and expands every statement of a kernel, in order; then adds the dissipation to
/// the `dt` outputs.
pub fn expand(def: &KernelDef) -> Result<Expansion> {
    let mut ex = Expander::new(def)?;
    let mut outputs: Vec<(String, N)> = Vec::new();
    // The `dt` outputs: (field, index in `outputs` of its first component).
    let mut evolved: Vec<(usize, usize)> = Vec::new();
    let mut dissipation: Option<&Dissipation> = None;
    for st in &def.stmts {
        let st = match st {
            Stmt::Fn(f) => {
                ex.function(f)?;
                continue;
            }
            Stmt::Dissipation(d) => {
                if dissipation.is_some() {
                    return Err(Error::new(
                        d.span,
                        "a second `dissipation(...)`: a kernel has one, for all its `dt` outputs",
                    ));
                }
                dissipation = Some(d);
                continue;
            }
            Stmt::Assign(a) => a,
        };
        let t = ex.statement(&st.name, &st.idx, &st.rhs, st.target)?;
        let (names, comps) = match st.target {
            Target::Let => continue,
            Target::Output => {
                let rank = st.idx.len();
                let name = st.name.to_string();
                let names: Vec<String> = (0..t.comps.len())
                    .map(|k| format!("{name}{}", comp_suffix(rank, k)))
                    .collect();
                (names, t.comps)
            }
            Target::Evolution => {
                let fi = ex.evolved_field(&st.name, &st.idx)?;
                if evolved.iter().any(|&(f, _)| f == fi) {
                    return Err(Error::new(
                        st.name.span(),
                        format!("`dt {}` is defined twice", st.name),
                    ));
                }
                evolved.push((fi, outputs.len()));
                let f = &ex.fields[fi];
                // The stored components, in the field's order.
                let comps = (0..t.comps.len())
                    .filter(|&k| f.stored_index(k))
                    .map(|k| t.comps[k])
                    .collect();
                (f.comp_names(), comps)
            }
        };
        let name = st.name.to_string();
        if let Some(dup) = names.iter().find(|n| outputs.iter().any(|(o, _)| o == *n)) {
            let msg = if *dup == name {
                format!("output `{name}` is defined twice")
            } else {
                format!("output `{name}` is defined twice: its component `{dup}` already exists")
            };
            return Err(Error::new(st.name.span(), msg));
        }
        outputs.extend(names.into_iter().zip(comps));
    }
    if outputs.is_empty() {
        return Err(Error::new(
            def.name.span(),
            "the kernel has no outputs: write at least one equation without `let`",
        ));
    }
    if let Some(d) = dissipation {
        ex.add_dissipation(d, &evolved, &mut outputs)?;
    }
    Ok(Expansion { ex, outputs })
}

/// A declared field, with where its components sit in the input vector.
pub struct Field {
    /// The declaration.
    pub decl: FieldDecl,
    /// Index positions.
    pub pos: Vec<Pos>,
    /// Index of its first component in the input vector.
    pub first: u16,
}

impl Field {
    /// Number of stored components.
    pub fn n_comps(&self) -> usize {
        if self.decl.attrs.symmetric {
            6
        } else {
            3usize.pow(self.pos.len() as u32)
        }
    }

    /// Offset of component `vals` (index values 0..3) from the first component.
    pub fn comp(&self, vals: &[u8]) -> u16 {
        if self.decl.attrs.symmetric {
            let (a, b) = (vals[0].min(vals[1]), vals[0].max(vals[1]));
            // GRChombo order 11, 12, 13, 22, 23, 33.
            [[0, 1, 2], [1, 3, 4], [2, 4, 5]][a as usize][b as usize]
        } else {
            vals.iter().fold(0u16, |acc, &v| acc * 3 + v as u16)
        }
    }

    /// Whether component `k` (row-major over all 3^rank index values) is stored: all of
    /// them, or for a symmetric field those with `i <= j`.
    pub fn stored_index(&self, k: usize) -> bool {
        !self.decl.attrs.symmetric || k / 3 <= k % 3
    }

    /// Names of the stored components: `chi`, `Gamma1`, `h11`, `h12`, ...
    pub fn comp_names(&self) -> Vec<String> {
        let name = self.decl.name.to_string();
        match (self.pos.len(), self.decl.attrs.symmetric) {
            (0, _) => vec![name],
            (2, true) => ["11", "12", "13", "22", "23", "33"]
                .iter()
                .map(|s| format!("{name}{s}"))
                .collect(),
            (r, false) => (0..3usize.pow(r as u32))
                .map(|k| format!("{name}{}", comp_suffix(r, k)))
                .collect(),
            _ => unreachable!("symmetric fields are rank 2"),
        }
    }
}

enum Sym {
    Field(usize),
    Param(u16),
    Const(f64),
    Let(Table),
    Fn(Rc<FnDef>),
}

/// The forms that look like calls but are not functions of the table
/// ([`crate::functions`]): no user function may take their names either.
const SPECIAL_FORMS: [&str; 3] = ["ricci", "ricci_scalar", "diff"];

/// One term of a product over summed indices: (expander, env of the left factor, env of the
/// right factor, metric weight) → node.
type ProductTerm<'a> =
    dyn FnMut(&mut Expander, &[u8; 128], &[u8; 128], Option<N>) -> Result<N> + 'a;

/// Built-in tensor names (only with a metric declared; `gamma` also needs the conformal
/// factor).
const BUILTIN_CHRIS: &str = "chris";
const BUILTIN_CHRIS_CONTRACTED: &str = "chris_contracted";
const BUILTIN_GAMMA: &str = "gamma";
const BUILTIN_TENSORS: [&str; 3] = [BUILTIN_CHRIS, BUILTIN_CHRIS_CONTRACTED, BUILTIN_GAMMA];
/// The cache keys of `gamma_ij` and `gamma^ij`.
const GAMMA_DOWN: &str = "gamma_ij";
const GAMMA_UP: &str = "gamma^ij";

/// The state of one kernel's expansion.
pub struct Expander {
    /// The DAG all components are built in.
    pub dag: Dag,
    /// Declared fields.
    pub fields: Vec<Field>,
    /// First-derivative slots: (input component, axis, stencil).
    pub d1_slots: Vec<(u16, u8, D1Kind)>,
    /// Second-derivative slots: (input component, a, b) with a <= b.
    pub d2_slots: Vec<(u16, u8, u8)>,
    /// The Γ sources the kernel's Ricci tensors use, described for the metadata.
    pub gamma_sources: Vec<String>,
    syms: HashMap<String, Sym>,
    metric: Option<usize>,
    chi: Option<usize>,
    ginv: Option<[[N; 3]; 3]>,
    cache: HashMap<String, Table>,
    free: FreeMap,
    /// Free indices of the nodes of the user functions' bodies.
    fn_free: FreeMap,
    /// The arguments of the function body being expanded, bound to their nodes (a new frame
    /// per call: a body sees only its own arguments).
    locals: HashMap<String, N>,
    /// Fields, parameters and intermediates bound to the variable of an enclosing `diff`
    /// (seen inside function bodies too, unless an argument shadows them).
    bound: HashMap<String, N>,
    /// Number of `diff` variables created so far.
    n_vars: u32,
}

impl Expander {
    /// Prepares the symbol table of a kernel.
    pub fn new(def: &KernelDef) -> Result<Self> {
        let mut e = Expander {
            dag: Dag::default(),
            fields: Vec::new(),
            d1_slots: Vec::new(),
            d2_slots: Vec::new(),
            gamma_sources: Vec::new(),
            syms: HashMap::new(),
            metric: None,
            chi: None,
            ginv: None,
            cache: HashMap::new(),
            free: FreeMap::new(),
            fn_free: FreeMap::new(),
            locals: HashMap::new(),
            bound: HashMap::new(),
            n_vars: 0,
        };
        let mut first = 0u16;
        for f in &def.fields {
            let name = f.name.to_string();
            e.declare(&name, f.name.span())?;
            let pos: Vec<Pos> = f.idx.iter().map(|i| i.pos).collect();
            if pos.len() > 3 {
                return Err(Error::new(
                    f.name.span(),
                    "fields of rank above 3 are not supported",
                ));
            }
            if f.attrs.symmetric && (pos.len() != 2 || pos[0] != pos[1]) {
                return Err(Error::new(f.name.span(), "`symmetric` applies to a rank-2 field with both indices down (`h_ij`) or both up"));
            }
            if f.attrs.metric {
                if !(f.attrs.symmetric && pos == [Pos::Lo, Pos::Lo]) {
                    return Err(Error::new(f.name.span(), "the metric must be a symmetric field with two lower indices, e.g. `h_ij (symmetric, metric)`"));
                }
                if let Some(m) = e.metric {
                    return Err(Error::new(
                        f.name.span(),
                        format!(
                            "only one field can be the metric, and `{}` already is",
                            e.fields[m].decl.name
                        ),
                    ));
                }
                e.metric = Some(e.fields.len());
            }
            if pos.len() == 2 && !f.attrs.symmetric {
                return Err(Error::new(
                    f.name.span(),
                    format!("rank-2 fields are stored as their 6 independent components: declare `{name}` with `({})`", if f.attrs.metric { "symmetric, metric" } else { "symmetric" }),
                ));
            }
            if f.attrs.conformal_factor {
                if !pos.is_empty() {
                    return Err(Error::new(
                        f.name.span(),
                        "the conformal factor must be a scalar field",
                    ));
                }
                if let Some(c) = e.chi {
                    return Err(Error::new(
                        f.name.span(),
                        format!(
                            "only one field can be the conformal factor, and `{}` already is",
                            e.fields[c].decl.name
                        ),
                    ));
                }
                e.chi = Some(e.fields.len());
            }
            let field = Field {
                decl: f.clone(),
                pos,
                first,
            };
            first += field.n_comps() as u16;
            e.syms.insert(name, Sym::Field(e.fields.len()));
            e.fields.push(field);
        }
        for (k, p) in def.params.iter().enumerate() {
            e.declare(&p.name.to_string(), p.name.span())?;
            e.syms.insert(p.name.to_string(), Sym::Param(k as u16));
        }
        e.syms
            .entry("pi".into())
            .or_insert(Sym::Const(std::f64::consts::PI));
        Ok(e)
    }

    fn declare(&self, name: &str, span: Span) -> Result<()> {
        if let Some(sym) = self.syms.get(name) {
            let what = match sym {
                Sym::Field(_) => "a field",
                Sym::Param(_) => "a parameter",
                Sym::Let(_) => "an intermediate (`let`)",
                Sym::Const(_) => "a built-in constant",
                Sym::Fn(_) => "a function",
            };
            return Err(Error::new(
                span,
                format!("`{name}` is declared twice: it is already {what}"),
            ));
        }
        if (self.metric.is_some() || name == BUILTIN_CHRIS) && BUILTIN_TENSORS.contains(&name) {
            return Err(Error::new(span, format!("`{name}` is a built-in name")));
        }
        if name == "d" {
            return Err(Error::new(
                span,
                "`d` is the derivative operator and cannot be a name",
            ));
        }
        Ok(())
    }

    /// Checks and expands one `let` or output statement, returning its components.
    pub fn statement(
        &mut self,
        name: &proc_macro2::Ident,
        lhs: &[Idx],
        rhs: &Expr,
        target: Target,
    ) -> Result<Table> {
        let mut free = FreeMap::new();
        let rf = check::check(rhs, self, &mut free)?;
        check::check_lhs(&name.to_string(), lhs, &rf, rhs.span())?;
        self.free = free;
        let pos: Vec<Pos> = lhs.iter().map(|i| i.pos).collect();
        let rank = lhs.len();
        let mut comps = Vec::with_capacity(3usize.pow(rank as u32));
        for k in 0..3usize.pow(rank as u32) {
            let mut env = [0u8; 128];
            let mut kk = k;
            for i in lhs.iter().rev() {
                env[i.letter as usize] = (kk % 3) as u8;
                kk /= 3;
            }
            comps.push(self.eval(rhs, &env)?);
        }
        let t = Table { pos, comps };
        if target == Target::Let {
            self.declare(&name.to_string(), name.span())?;
            self.syms.insert(name.to_string(), Sym::Let(t.clone()));
        }
        Ok(t)
    }

    /// Checks a user function's body and makes the function callable by the statements
    /// after it.
    pub fn function(&mut self, f: &FnDef) -> Result<()> {
        let name = f.name.to_string();
        if F::named(&name).is_some_and(|f| f.spec().callable)
            || SPECIAL_FORMS.contains(&name.as_str())
        {
            return Err(Error::new(
                f.name.span(),
                format!("`{name}` is a built-in function and cannot be redefined"),
            ));
        }
        self.declare(&name, f.name.span())?;
        let f = Rc::new(f.clone());
        let mut free = FreeMap::new();
        check::check(
            &f.body,
            &FnScope {
                ex: self,
                args: &f.args,
            },
            &mut free,
        )?;
        self.fn_free.extend(free);
        self.syms.insert(name, Sym::Fn(f));
        Ok(())
    }

    /// The node a scalar name is bound to by a function frame or a `diff`, if any.
    fn local(&self, name: &str) -> Option<N> {
        self.locals
            .get(name)
            .or_else(|| self.bound.get(name))
            .copied()
    }

    fn free_of(&self, e: &Expr) -> &[Idx] {
        let k = key(e);
        self.free
            .get(&k)
            .or_else(|| self.fn_free.get(&k))
            .expect("checked: every node has its free indices")
    }

    /// Expands a call of the user function `def` with the argument values `values`, in a
    /// frame of its own arguments.
    fn call_fn(&mut self, def: &FnDef, values: Vec<N>) -> Result<N> {
        let frame = def.args.iter().map(|a| a.to_string()).zip(values).collect();
        let caller = std::mem::replace(&mut self.locals, frame);
        let r = self.eval(&def.body, &[0; 128]);
        self.locals = caller;
        r
    }

    /// `diff(e, var)` at the index values `env`: `e` is expanded with `var` bound to a fresh
    /// variable leaf, differentiated with respect to it, and the leaf replaced by the value
    /// of `var`.
    fn diff(&mut self, e: &Expr, var: &Expr, env: &[u8; 128]) -> Result<N> {
        let Expr::Ref { name, .. } = var else {
            unreachable!("checked: the variable of diff is a name")
        };
        let value = self.eval(var, env)?;
        let leaf = self.dag.leaf(Op::Var(self.n_vars));
        self.n_vars += 1;
        let name = name.to_string();
        // A function argument is bound in the current frame; any other name in `bound`.
        let map = if self.locals.contains_key(&name) {
            &mut self.locals
        } else {
            &mut self.bound
        };
        let old = map.insert(name.clone(), leaf);
        let r = self.eval(e, env);
        let map = if self.locals.contains_key(&name) {
            &mut self.locals
        } else {
            &mut self.bound
        };
        match old {
            Some(v) => map.insert(name, v),
            None => map.remove(&name),
        };
        let t = self.dag.tangent(r?, leaf);
        Ok(self.dag.subst(t, leaf, value))
    }

    /// The metric component g_ab (a field input).
    fn g(&mut self, a: u8, b: u8) -> N {
        let f = &self.fields[self.metric.expect("checked: metric declared")];
        let i = f.first + f.comp(&[a, b]);
        self.dag.leaf(Op::Input(i))
    }

    /// The inverse metric g^ab, computed once per point by the cofactor formula (as
    /// GRChombo's `compute_inverse_sym`).
    pub fn ginv(&mut self, a: u8, b: u8) -> N {
        if self.ginv.is_none() {
            let h: [[N; 3]; 3] =
                std::array::from_fn(|i| std::array::from_fn(|j| self.g(i as u8, j as u8)));
            let d = &mut self.dag;
            let cof = |d: &mut Dag, a: usize, b: usize, c: usize, e: usize| {
                let p = d.mul(h[a][b], h[c][e]);
                let q = d.mul(h[a][e], h[c][b]);
                d.sub(p, q)
            };
            let c00 = cof(d, 1, 1, 2, 2);
            let c01 = {
                let p = d.mul(h[0][2], h[1][2]);
                let q = d.mul(h[0][1], h[2][2]);
                d.sub(p, q)
            };
            let c02 = {
                let p = d.mul(h[0][1], h[1][2]);
                let q = d.mul(h[0][2], h[1][1]);
                d.sub(p, q)
            };
            let c11 = cof(d, 0, 0, 2, 2);
            let c12 = {
                let p = d.mul(h[0][1], h[0][2]);
                let q = d.mul(h[0][0], h[1][2]);
                d.sub(p, q)
            };
            let c22 = cof(d, 0, 0, 1, 1);
            // det = h00 c00 + h01 c01 + h02 c02
            let t0 = d.mul(h[0][0], c00);
            let t1 = d.mul(h[0][1], c01);
            let t2 = d.mul(h[0][2], c02);
            let s = d.add(t0, t1);
            let det = d.add(s, t2);
            let inv = d.recip(det);
            let m = |d: &mut Dag, c: N| d.mul(c, inv);
            let (i00, i01, i02, i11, i12, i22) = (
                m(d, c00),
                m(d, c01),
                m(d, c02),
                m(d, c11),
                m(d, c12),
                m(d, c22),
            );
            self.ginv = Some([[i00, i01, i02], [i01, i11, i12], [i02, i12, i22]]);
        }
        self.ginv.unwrap()[a as usize][b as usize]
    }

    /// The matrix that turns an index of declared position `decl` into position `used`.
    fn mover(&mut self, decl: Pos, a: u8, b: u8) -> N {
        match decl {
            Pos::Lo => self.ginv(a, b),
            Pos::Up => self.g(a, b),
        }
    }

    /// A first-derivative slot node: the centred first derivative.
    pub fn d1(&mut self, input: u16, axis: u8) -> N {
        self.line(input, axis, D1Kind::Centred)
    }

    /// The node of the 1-D stencil `kind` of input `input` along `axis` (a first-derivative
    /// slot).
    fn line(&mut self, input: u16, axis: u8, kind: D1Kind) -> N {
        let key = (input, axis, kind);
        let s = match self.d1_slots.iter().position(|&x| x == key) {
            Some(s) => s,
            None => {
                self.d1_slots.push(key);
                self.d1_slots.len() - 1
            }
        };
        self.dag.leaf(Op::D1(s as u16))
    }

    /// `v^k ∂_k u[input]` with the one-sided stencils GRTeclyn's `advection_term` chooses:
    /// along each axis the upwind one where `v^k > 0`, else the downwind one, as
    /// `v⁺ · upwind + v⁻ · downwind` with `(v⁺, v⁻) = (v, 0)` or `(0, v)` (each product
    /// exact, so the value is that of the chosen stencil times v). The choice is a step
    /// function of v (zero derivative); at v = 0 the downwind stencil is chosen, so the
    /// derivative with respect to v there is the downwind one.
    fn advection(&mut self, vector: usize, input: u16) -> N {
        let mut terms = Vec::with_capacity(6);
        for k in 0..3u8 {
            let v = self.field_comp(vector, &[k]);
            let zero = self.dag.c(0.0);
            let down = self.dag.call(F::builtin("ge01"), &[zero, v]);
            let one = self.dag.c(1.0);
            let up = self.dag.sub(one, down);
            let (vp, vm) = (self.dag.mul(v, up), self.dag.mul(v, down));
            let du = self.line(input, k, D1Kind::Upwind);
            let dd = self.line(input, k, D1Kind::Downwind);
            terms.push(self.dag.mul(vp, du));
            terms.push(self.dag.mul(vm, dd));
        }
        self.dag.sum(&terms)
    }

    /// The field a `dt X` statement evolves, checking that its indices are the declared ones.
    fn evolved_field(&self, name: &proc_macro2::Ident, idx: &[Idx]) -> Result<usize> {
        let Some(Sym::Field(fi)) = self.syms.get(&name.to_string()) else {
            return Err(Error::new(
                name.span(),
                format!("`dt {name}` of a name that is not a field: `dt X = ...;` gives the time derivative of a field declared in `fields {{ ... }}`"),
            ));
        };
        let f = &self.fields[*fi];
        if f.pos.len() != idx.len() || idx.iter().zip(&f.pos).any(|(i, p)| i.pos != *p) {
            let decl: String = f
                .pos
                .iter()
                .zip("ijk".chars())
                .map(|(p, l)| format!("{}{l}", p.mark()))
                .collect();
            return Err(Error::new(
                name.span(),
                format!("`dt {name}` must be written with the field's declared indices, `dt {name}{decl}`"),
            ));
        }
        Ok(*fi)
    }

    /// Adds `sigma · Σ_axes dissipation(X)` to the outputs of every `dt X` but those `d`
    /// excepts (in the order x, y, z, each term added to the sum so far, as GRTeclyn's
    /// `add_dissipation`).
    fn add_dissipation(
        &mut self,
        d: &Dissipation,
        evolved: &[(usize, usize)],
        outputs: &mut [(String, N)],
    ) -> Result<()> {
        if evolved.is_empty() {
            return Err(Error::new(
                d.span,
                "`dissipation(...)` without `dt` statements: dissipation is added to the time derivatives `dt X = ...;` of evolved fields",
            ));
        }
        let sigma = match self.syms.get(&d.sigma.to_string()) {
            Some(Sym::Param(p)) => self.dag.leaf(Op::Param(*p)),
            _ => {
                return Err(Error::new(
                    d.sigma.span(),
                    format!("the dissipation coefficient `{}` is not a parameter: declare it in `params {{ }}`", d.sigma),
                ))
            }
        };
        for e in &d.except {
            let fi = match self.syms.get(&e.to_string()) {
                Some(Sym::Field(fi)) => *fi,
                _ => {
                    return Err(Error::new(
                        e.span(),
                        format!("`except {e}`: `{e}` is not a field"),
                    ))
                }
            };
            if !evolved.iter().any(|&(f, _)| f == fi) {
                return Err(Error::new(
                    e.span(),
                    format!(
                        "`except {e}`: the kernel has no `dt {e}` to leave without dissipation"
                    ),
                ));
            }
        }
        for &(fi, first) in evolved {
            if d.except.iter().any(|e| *e == self.fields[fi].decl.name) {
                continue;
            }
            let f = &self.fields[fi];
            let inputs: Vec<u16> = (0..f.n_comps() as u16).map(|c| f.first + c).collect();
            for (k, input) in inputs.into_iter().enumerate() {
                let mut out = outputs[first + k].1;
                for axis in 0..3 {
                    let ko = self.line(input, axis, D1Kind::Dissipation);
                    let t = self.dag.mul(sigma, ko);
                    out = self.dag.add(out, t);
                }
                outputs[first + k].1 = out;
            }
        }
        Ok(())
    }

    /// A second-derivative slot node (the order of the axes does not matter).
    pub fn d2(&mut self, input: u16, a: u8, b: u8) -> N {
        let key = (input, a.min(b), a.max(b));
        let s = match self.d2_slots.iter().position(|&x| x == key) {
            Some(s) => s,
            None => {
                self.d2_slots.push(key);
                self.d2_slots.len() - 1
            }
        };
        self.dag.leaf(Op::D2(s as u16))
    }

    /// Field component node.
    pub fn field_comp(&mut self, fi: usize, vals: &[u8]) -> N {
        let f = &self.fields[fi];
        let i = f.first + f.comp(vals);
        self.dag.leaf(Op::Input(i))
    }

    /// Derivative of a field component: `vals` = field index values, `axes` = derivative axes.
    pub fn field_deriv(&mut self, fi: usize, vals: &[u8], axes: &[u8]) -> N {
        let f = &self.fields[fi];
        let i = f.first + f.comp(vals);
        match axes {
            [a] => self.d1(i, *a),
            [a, b] => self.d2(i, *a, *b),
            _ => unreachable!("checked: at most second derivatives"),
        }
    }

    fn builtin_table(&mut self, name: &str, span: Span) -> Result<Table> {
        if let Some(t) = self.cache.get(name) {
            return Ok(t.clone());
        }
        let t = match name {
            BUILTIN_CHRIS => geometry::chris_lll(self),
            BUILTIN_CHRIS_CONTRACTED => geometry::chris_contracted(self),
            GAMMA_DOWN => geometry::physical_metric(self),
            GAMMA_UP => geometry::physical_inverse_metric(self),
            _ => return Err(Error::new(span, format!("unknown built-in `{name}`"))),
        };
        self.cache.insert(name.to_string(), t.clone());
        Ok(t)
    }

    fn gamma_source(&self, args: &[Expr], span: Span) -> Result<GammaSource> {
        let span = match args {
            [a] => a.span(),
            _ => span,
        };
        let bad = || {
            Error::new(
                span,
                "wrong argument of a Ricci tensor: it must say which Γ^i the Ricci tensor uses, either the name of an evolved vector field with an upper index (e.g. `ricci(Gamma)_ij`) or `metric` for the Γ^i computed from the metric (`ricci(metric)_ij`)",
            )
        };
        let [Expr::Ref { name, idx }] = args else {
            return Err(bad());
        };
        if !idx.is_empty() {
            return Err(bad());
        }
        if name == "metric" {
            return Ok(GammaSource::Metric);
        }
        match self.syms.get(&name.to_string()) {
            Some(Sym::Field(fi)) if self.fields[*fi].pos == [Pos::Up] => {
                Ok(GammaSource::Field(*fi))
            }
            _ => Err(bad()),
        }
    }

    fn require_conformal(&self, func: &str, span: Span) -> Result<()> {
        if self.metric.is_none() || self.chi.is_none() {
            return Err(Error::new(
                span,
                format!("`{func}` needs the conformal decomposition: declare the conformal metric `(symmetric, metric)` and the scalar `(conformal_factor)` among the fields"),
            ));
        }
        Ok(())
    }

    fn ricci(&mut self, src: GammaSource) -> Table {
        let key = format!("ricci:{src:?}");
        if let Some(t) = self.cache.get(&key) {
            return t.clone();
        }
        let desc = match src {
            GammaSource::Field(fi) => format!("evolved {}", self.fields[fi].decl.name),
            GammaSource::Metric => "metric".to_string(),
        };
        if !self.gamma_sources.contains(&desc) {
            self.gamma_sources.push(desc);
        }
        let t = geometry::ricci(self, src);
        self.cache.insert(key, t.clone());
        t
    }

    /// The value of the scalar conformal factor.
    pub fn chi_node(&mut self) -> N {
        let fi = self.chi.expect("checked: conformal factor declared");
        self.field_comp(fi, &[])
    }

    /// Evaluates an expression at the index values in `env` (indexed by letter). A constant
    /// that folds to an infinity or a NaN is an error at the expression that makes it.
    fn eval(&mut self, e: &Expr, env: &[u8; 128]) -> Result<N> {
        let n = self.eval_node(e, env)?;
        if self.dag.non_finite {
            let v = self.dag.ops.iter().rev().find_map(|op| match *op {
                Op::Const(b) if !f64::from_bits(b).is_finite() => Some(f64::from_bits(b)),
                _ => None,
            });
            return Err(Error::new(
                e.op_span(),
                format!(
                    "this constant evaluates to {}: a kernel's constants must be finite",
                    v.unwrap_or(f64::NAN)
                ),
            ));
        }
        Ok(n)
    }

    fn eval_node(&mut self, e: &Expr, env: &[u8; 128]) -> Result<N> {
        Ok(match e {
            Expr::Num { value, .. } => self.dag.c(*value),
            Expr::Neg(a, _) => {
                let x = self.eval(a, env)?;
                self.dag.neg(x)
            }
            Expr::Add(a, b, sub) => {
                let x = self.eval(a, env)?;
                let y = self.eval(b, env)?;
                if *sub {
                    self.dag.sub(x, y)
                } else {
                    self.dag.add(x, y)
                }
            }
            Expr::Div(a, b, _) => {
                let x = self.eval(a, env)?;
                let y = self.eval(b, env)?;
                self.dag.div(x, y)
            }
            Expr::Pow(a, n, _) => {
                let x = self.eval(a, env)?;
                self.dag.powi(x, *n)
            }
            Expr::Mul(a, b) => {
                let fa = self.free_of(a).to_vec();
                let fb = self.free_of(b).to_vec();
                let dummies: Vec<(char, Pos, Pos)> = fa
                    .iter()
                    .filter_map(|i| {
                        fb.iter()
                            .find(|j| j.letter == i.letter)
                            .map(|j| (i.letter, i.pos, j.pos))
                    })
                    .collect();
                let mut terms = Vec::new();
                self.sum_dummies(
                    &dummies,
                    0,
                    &mut env.clone(),
                    &mut env.clone(),
                    None,
                    &mut |s, ea, eb, w| {
                        let x = s.eval(a, ea)?;
                        let y = s.eval(b, eb)?;
                        let m = s.dag.mul(x, y);
                        Ok(match w {
                            Some(w) => s.dag.mul(w, m),
                            None => m,
                        })
                    },
                    &mut terms,
                )?;
                self.dag.sum(&terms)
            }
            Expr::Ref { name, idx }
                if idx.is_empty() && self.local(&name.to_string()).is_some() =>
            {
                self.local(&name.to_string()).expect("matched")
            }
            Expr::Ref { name, idx } => {
                let name_s = name.to_string();
                match self.syms.get(&name_s) {
                    Some(Sym::Param(p)) => self.dag.leaf(Op::Param(*p)),
                    Some(Sym::Const(c)) => {
                        let c = *c;
                        self.dag.c(c)
                    }
                    Some(Sym::Field(fi))
                        if Some(*fi) == self.metric && idx.iter().any(|i| i.pos == Pos::Up) =>
                    {
                        // The metric with raised indices is the inverse metric (h^ij) or the
                        // identity (h^i_j), not a contraction of the metric with its inverse.
                        let written: Vec<Pos> = idx.iter().map(|i| i.pos).collect();
                        if written == [Pos::Up, Pos::Up] {
                            self.eval_indexed(&written, idx, env, &mut |s, v| s.ginv(v[0], v[1]))?
                        } else {
                            self.eval_indexed(&written, idx, env, &mut |s, v| {
                                s.dag.c(if v[0] == v[1] { 1.0 } else { 0.0 })
                            })?
                        }
                    }
                    Some(Sym::Field(fi)) => {
                        let fi = *fi;
                        let decl = self.fields[fi].pos.clone();
                        self.eval_indexed(&decl, idx, env, &mut |s, vals| s.field_comp(fi, vals))?
                    }
                    Some(Sym::Let(t)) => {
                        let t = t.clone();
                        self.eval_indexed(&t.pos, idx, env, &mut |_, vals| t.at(vals))?
                    }
                    Some(Sym::Fn(_)) => unreachable!("checked: a function is only called"),
                    None => {
                        // `gamma^ij` is the inverse physical metric, not γ_ij raised with h.
                        let table = match name_s.as_str() {
                            BUILTIN_GAMMA if idx.iter().all(|i| i.pos == Pos::Up) => GAMMA_UP,
                            BUILTIN_GAMMA => GAMMA_DOWN,
                            other => other,
                        };
                        let t = self.builtin_table(table, name.span())?;
                        self.eval_indexed(&t.pos, idx, env, &mut |_, vals| t.at(vals))?
                    }
                }
            }
            Expr::Advec { vector, target, .. } => {
                let (Some(Sym::Field(vi)), Expr::Ref { name, idx }) =
                    (self.syms.get(&vector.to_string()), target.as_ref())
                else {
                    unreachable!("checked")
                };
                let vi = *vi;
                let Some(Sym::Field(fi)) = self.syms.get(&name.to_string()) else {
                    unreachable!("checked")
                };
                let fi = *fi;
                let decl = self.fields[fi].pos.clone();
                self.eval_indexed(&decl, idx, env, &mut |s, vals| {
                    let f = &s.fields[fi];
                    let input = f.first + f.comp(vals);
                    s.advection(vi, input)
                })?
            }
            Expr::Deriv { axes, target, .. } => {
                let Expr::Ref { name, idx } = target.as_ref() else {
                    unreachable!("checked")
                };
                let Some(Sym::Field(fi)) = self.syms.get(&name.to_string()) else {
                    unreachable!("checked")
                };
                let fi = *fi;
                let rank = idx.len();
                let mut all = idx.clone();
                all.extend(axes.iter().copied());
                let decl: Vec<Pos> = all.iter().map(|i| i.pos).collect();
                self.eval_indexed(&decl, &all, env, &mut |s, vals| {
                    s.field_deriv(fi, &vals[..rank], &vals[rank..])
                })?
            }
            Expr::Call { func, args, idx } => {
                let f = func.to_string();
                match f.as_str() {
                    "ricci" | "ricci_scalar" => {
                        let src = self.gamma_source(args, func.span())?;
                        let r = self.ricci(src);
                        if f == "ricci" {
                            self.eval_indexed(&r.pos, idx, env, &mut |_, vals| r.at(vals))?
                        } else {
                            let mut terms = Vec::new();
                            for i in 0..3 {
                                for j in 0..3 {
                                    let gi = self.ginv(i, j);
                                    terms.push(self.dag.mul(gi, r.at(&[i, j])));
                                }
                            }
                            let tr = self.dag.sum(&terms);
                            let chi = self.chi_node();
                            self.dag.mul(chi, tr)
                        }
                    }
                    "diff" => self.diff(&args[0], &args[1], env)?,
                    _ if matches!(self.syms.get(&f), Some(Sym::Fn(_))) => {
                        let Some(Sym::Fn(def)) = self.syms.get(&f) else {
                            unreachable!("matched")
                        };
                        let def = Rc::clone(def);
                        let mut xs = Vec::new();
                        for a in args {
                            xs.push(self.eval(a, env)?);
                        }
                        self.call_fn(&def, xs)?
                    }
                    _ => {
                        let f = F::named(&f)
                            .filter(|f| f.spec().callable)
                            .unwrap_or_else(|| unreachable!("checked by Scope::call"));
                        let mut xs = Vec::new();
                        for a in args {
                            xs.push(self.eval(a, env)?);
                        }
                        self.dag.call(f, &xs)
                    }
                }
            }
        })
    }

    /// Enumerates the values of summed indices shared by two factors. Same-position pairs get
    /// the metric (or inverse metric) between them as the weight `w`.
    #[allow(clippy::too_many_arguments)]
    fn sum_dummies(
        &mut self,
        dummies: &[(char, Pos, Pos)],
        k: usize,
        ea: &mut [u8; 128],
        eb: &mut [u8; 128],
        w: Option<N>,
        f: &mut ProductTerm<'_>,
        out: &mut Vec<N>,
    ) -> Result<()> {
        if k == dummies.len() {
            out.push(f(self, ea, eb, w)?);
            return Ok(());
        }
        let (l, pa, pb) = dummies[k];
        for p in 0..3u8 {
            if pa != pb {
                ea[l as usize] = p;
                eb[l as usize] = p;
                self.sum_dummies(dummies, k + 1, ea, eb, w, f, out)?;
            } else {
                for q in 0..3u8 {
                    ea[l as usize] = p;
                    eb[l as usize] = q;
                    // Two lower indices: contract with g^pq; two upper: with g_pq.
                    let m = match pa {
                        Pos::Lo => self.ginv(p, q),
                        Pos::Up => self.g(p, q),
                    };
                    let w2 = match w {
                        Some(w) => self.dag.mul(w, m),
                        None => m,
                    };
                    self.sum_dummies(dummies, k + 1, ea, eb, Some(w2), f, out)?;
                }
            }
        }
        Ok(())
    }

    /// Evaluates a tensor reference written with indices `idx` (possibly with traces and
    /// positions other than the declared ones) from its components at declared positions.
    fn eval_indexed(
        &mut self,
        decl: &[Pos],
        idx: &[Idx],
        env: &[u8; 128],
        comp: &mut dyn FnMut(&mut Self, &[u8]) -> N,
    ) -> Result<N> {
        // Slot values: free letters come from env; repeated letters are summed.
        let mut terms = Vec::new();
        let n = idx.len();
        let mut vals = vec![0u8; n];
        self.trace_loop(decl, idx, env, 0, &mut vals, None, comp, &mut terms);
        Ok(self.dag.sum(&terms))
    }

    #[allow(clippy::too_many_arguments)]
    fn trace_loop(
        &mut self,
        decl: &[Pos],
        idx: &[Idx],
        env: &[u8; 128],
        s: usize,
        vals: &mut Vec<u8>,
        w: Option<N>,
        comp: &mut dyn FnMut(&mut Self, &[u8]) -> N,
        out: &mut Vec<N>,
    ) {
        if s == idx.len() {
            let c = self.moved(decl, idx, vals, 0, comp);
            out.push(match w {
                Some(w) => self.dag.mul(w, c),
                None => c,
            });
            return;
        }
        let l = idx[s].letter;
        let first = idx.iter().position(|i| i.letter == l).unwrap();
        let second = idx.iter().rposition(|i| i.letter == l).unwrap();
        if first == second {
            vals[s] = env[l as usize];
            self.trace_loop(decl, idx, env, s + 1, vals, w, comp, out);
        } else if s == second {
            // Value already chosen together with the first occurrence.
            self.trace_loop(decl, idx, env, s + 1, vals, w, comp, out);
        } else {
            for p in 0..3u8 {
                if idx[first].pos != idx[second].pos {
                    vals[first] = p;
                    vals[second] = p;
                    self.trace_loop(decl, idx, env, s + 1, vals, w, comp, out);
                } else {
                    for q in 0..3u8 {
                        vals[first] = p;
                        vals[second] = q;
                        let m = match idx[first].pos {
                            Pos::Lo => self.ginv(p, q),
                            Pos::Up => self.g(p, q),
                        };
                        let w2 = match w {
                            Some(w) => self.dag.mul(w, m),
                            None => m,
                        };
                        self.trace_loop(decl, idx, env, s + 1, vals, Some(w2), comp, out);
                    }
                }
            }
        }
    }

    /// Component at slot values `vals` with the written positions, raising or lowering every
    /// slot whose written position differs from the declared one.
    fn moved(
        &mut self,
        decl: &[Pos],
        idx: &[Idx],
        vals: &[u8],
        s: usize,
        comp: &mut dyn FnMut(&mut Self, &[u8]) -> N,
    ) -> N {
        if s == idx.len() {
            return comp(self, vals);
        }
        if idx[s].pos == decl[s] {
            return self.moved(decl, idx, vals, s + 1, comp);
        }
        let mut terms = Vec::new();
        let mut v = vals.to_vec();
        for a in 0..3u8 {
            v[s] = a;
            let m = self.mover(decl[s], vals[s], a);
            let c = self.moved(decl, idx, &v, s + 1, comp);
            terms.push(self.dag.mul(m, c));
        }
        self.dag.sum(&terms)
    }
}

impl Conformal for Expander {
    fn dag(&mut self) -> &mut Dag {
        &mut self.dag
    }
    fn h(&mut self, i: u8, j: u8) -> N {
        let m = self.metric.expect("checked: metric declared");
        self.field_comp(m, &[i, j])
    }
    fn dh(&mut self, i: u8, j: u8, k: u8) -> N {
        let m = self.metric.expect("checked: metric declared");
        self.field_deriv(m, &[i, j], &[k])
    }
    fn ddh(&mut self, i: u8, j: u8, k: u8, l: u8) -> N {
        let m = self.metric.expect("checked: metric declared");
        self.field_deriv(m, &[i, j], &[k, l])
    }
    fn ginv(&mut self, a: u8, b: u8) -> N {
        Expander::ginv(self, a, b)
    }
    fn chi(&mut self) -> N {
        self.chi_node()
    }
    fn d_chi(&mut self, axes: &[u8]) -> N {
        let c = self.chi.expect("checked: conformal factor declared");
        self.field_deriv(c, &[], axes)
    }
    fn vector(&mut self, field: usize, k: u8) -> N {
        self.field_comp(field, &[k])
    }
    fn d_vector(&mut self, field: usize, k: u8, j: u8) -> N {
        self.field_deriv(field, &[k], &[j])
    }
}

impl Scope for Expander {
    fn lookup(&self, name: &str, idx: &[Idx], span: Span) -> Result<SymKind> {
        match self.syms.get(name) {
            Some(Sym::Field(fi)) => Ok(SymKind::Field { decl: self.fields[*fi].pos.clone() }),
            Some(Sym::Param(_)) | Some(Sym::Const(_)) => Ok(SymKind::Scalar),
            Some(Sym::Let(t)) => Ok(SymKind::Tensor { decl: t.pos.clone() }),
            Some(Sym::Fn(_)) => Err(Error::new(
                span,
                format!("`{name}` is a function: call it with its arguments, `{name}(...)`"),
            )),
            None => match name {
                BUILTIN_CHRIS | BUILTIN_CHRIS_CONTRACTED => {
                    if self.metric.is_none() {
                        return Err(Error::new(span, format!("the built-in `{name}` needs a metric: declare one field with `(symmetric, metric)`")));
                    }
                    Ok(SymKind::Tensor {
                        decl: if name == BUILTIN_CHRIS { vec![Pos::Lo; 3] } else { vec![Pos::Up] },
                    })
                }
                BUILTIN_GAMMA => {
                    if self.metric.is_none() || self.chi.is_none() {
                        return Err(Error::new(span, "the built-in physical metric `gamma` (γ_ij = h_ij / χ) needs the conformal metric `(symmetric, metric)` and the `(conformal_factor)` among the fields"));
                    }
                    Ok(SymKind::PhysicalMetric)
                }
                "d" => Err(Error::new(
                    span,
                    "`d` is the derivative operator: write it with one lower index, `d_i X` (for an upper index, raise it outside: `h^ij d_j X`)",
                )),
                _ if name.rfind('_').is_some_and(|p| self.syms.contains_key(&name[..p])) => {
                    let p = name.rfind('_').unwrap();
                    Err(Error::new(
                        span,
                        format!("unknown field `{name}`: `{}` after `_` is not a list of indices (index letters are {})", &name[p + 1..], crate::parse::INDEX_LETTERS),
                    ))
                }
                _ if idx.is_empty() => Err(Error::new(
                    span,
                    format!("unknown name `{name}`: it is not a declared field, parameter, intermediate (`let`) or built-in; if it is a run-time parameter, declare it in `params {{ }}`"),
                )),
                _ => Err(Error::new(
                    span,
                    format!("unknown field `{name}`: it is not a declared field, intermediate (`let`) or built-in tensor (index letters are {})", crate::parse::INDEX_LETTERS),
                )),
            },
        }
    }

    fn has_metric(&self) -> bool {
        self.metric.is_some()
    }

    fn call(&self, func: &str, args: &[Expr], span: Span) -> Result<Vec<Pos>> {
        let want = |n: usize| -> Result<()> {
            if args.len() != n {
                let n_args = |n: usize| {
                    if n == 1 {
                        "1 argument".to_string()
                    } else {
                        format!("{n} arguments")
                    }
                };
                return Err(Error::new(
                    span,
                    format!("`{func}` takes {}, got {}", n_args(n), args.len()),
                ));
            }
            Ok(())
        };
        if let Some(f) = F::named(func).filter(|f| f.spec().callable) {
            return want(f.spec().arity).map(|_| vec![]);
        }
        match func {
            "ricci" | "ricci_scalar" => {
                self.require_conformal(func, span)?;
                self.gamma_source(args, span)?;
                Ok(if func == "ricci" { vec![Pos::Lo, Pos::Lo] } else { vec![] })
            }
            _ => match self.syms.get(func) {
                Some(Sym::Fn(f)) => want(f.args.len()).map(|_| vec![]),
                Some(Sym::Field(_) | Sym::Param(_) | Sym::Let(_) | Sym::Const(_)) => Err(Error::new(
                    span,
                    format!("`{func}` is not a function: a name followed by `(` is a call; to multiply `{func}` by a parenthesised expression write `{func} * (...)`"),
                )),
                _ => Err(Error::new(
                    span,
                    format!("unknown function `{func}`: the DSL knows {}, diff(expr, x), ricci(G)_ij, ricci_scalar(G) and the functions defined with `fn` before this statement", functions::callable_names().join(", ")),
                )),
            },
        }
    }
}

/// The scope of a user function's body: its arguments, the parameters, the constants and the
/// functions defined before it (no fields, intermediates or built-in tensors, so that the
/// function is a function of its arguments only).
struct FnScope<'a> {
    ex: &'a Expander,
    args: &'a [proc_macro2::Ident],
}

impl Scope for FnScope<'_> {
    fn lookup(&self, name: &str, idx: &[Idx], span: Span) -> Result<SymKind> {
        if self.args.iter().any(|a| a == name) {
            return Ok(SymKind::Arg);
        }
        let what = match self.ex.syms.get(name) {
            Some(Sym::Field(_)) => "a field",
            Some(Sym::Let(_)) => "an intermediate (`let`)",
            None if BUILTIN_TENSORS.contains(&name) => "a built-in tensor",
            _ => return self.ex.lookup(name, idx, span),
        };
        Err(Error::new(
            span,
            format!("`{name}` is {what}: a function body can use only its arguments, the parameters and constants (pass `{name}` as an argument)"),
        ))
    }

    fn has_metric(&self) -> bool {
        false
    }

    fn call(&self, func: &str, args: &[Expr], span: Span) -> Result<Vec<Pos>> {
        if matches!(func, "ricci" | "ricci_scalar") {
            return Err(Error::new(
                span,
                format!("`{func}` is a tensor of the fields: a function body can use only its arguments, the parameters and constants"),
            ));
        }
        self.ex.call(func, args, span)
    }
}
