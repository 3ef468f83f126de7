//! A fuzz driver of the `constraint!` DSL on stable Rust (cargo-fuzz needs nightly's
//! sanitizers): it generates token streams from a seed corpus of the workspace's kernels
//! (`corpus/`), by token-level mutation and splicing and from a small random grammar, with a
//! deterministic RNG, and runs the macro's front end (parse, check, expand) on each, and the
//! whole pipeline on one in 64. Every input must give either a kernel or a DSL error
//! (`syn::Error`); a panic stops the run and prints the input.
//!
//! `cargo run --release -- [INPUTS] [SEED]` (defaults 1000000 and 1). The macro's modules are
//! compiled into this binary from `../gr-macros/src` (a proc-macro crate cannot be linked).

// The modules of gr-macros, at the paths of its crate root.
#[path = "../../gr-macros/src/adjoint.rs"]
mod adjoint;
#[path = "../../gr-macros/src/ast.rs"]
mod ast;
#[path = "../../gr-macros/src/check.rs"]
mod check;
#[path = "../../gr-macros/src/dag.rs"]
mod dag;
#[path = "../../gr-macros/src/emit/mod.rs"]
mod emit;
#[path = "../../gr-macros/src/expand.rs"]
mod expand;
#[path = "../../gr-macros/src/functions.rs"]
mod functions;
#[path = "../../gr-macros/src/geometry.rs"]
mod geometry;
#[path = "../../gr-macros/src/parse.rs"]
mod parse;
#[path = "../../gr-macros/src/pipeline.rs"]
mod pipeline;

use std::panic::{self, AssertUnwindSafe};
use std::time::Instant;

use proc_macro2::{Group, TokenStream, TokenTree};

#[path = "rng.rs"]
mod rng;
use rng::Rng;

/// Tokens worth inserting: the DSL's keywords, names, operators and awkward numbers.
const WORDS: &[&str] = &[
    "let",
    "fn",
    "order",
    "fields",
    "params",
    "pub",
    "struct",
    "crate",
    "d_i",
    "d_j",
    "d_k",
    "K",
    "chi",
    "h_ij",
    "h",
    "A_ij",
    "Gamma",
    "Gamma^i",
    "chris",
    "chris_contracted",
    "gamma",
    "gamma_ij",
    "ricci",
    "ricci_scalar",
    "metric",
    "diff",
    "sqrt",
    "exp",
    "ln",
    "tanh",
    "pow",
    "dt",
    "advec",
    "dissipation",
    "except",
    "abs",
    "max",
    "min",
    "sign",
    "ge01",
    "pi",
    "ij",
    "k_ij",
    "ii",
    "x",
    "y",
    "i",
    "symmetric",
    "conformal_factor",
    "0",
    "1",
    "2",
    "3",
    "6",
    "1e308",
    "1e-308",
    "0.0",
    "1000",
    "2/3",
    "-1",
    "+",
    "-",
    "*",
    "/",
    "^",
    "=",
    ";",
    ",",
    "_",
    "#",
    "::",
    "$",
    "&",
    "(x)",
    "(0)",
    "(1, 2)",
    "()",
    "{}",
    "[]",
    "{ a }",
    "(symmetric, metric)",
    "d_i d_j",
    "^ -2",
    "^ (-1)",
    "^ 1000",
    "^ 2147483647",
    "'c'",
    "\"s\"",
    "1u8",
    "0x10",
];

fn parse(s: &str) -> TokenStream {
    s.parse().unwrap_or_default()
}

/// Mutates a token list in place: delete, duplicate, swap, replace, insert, splice, or the
/// same inside a random group.
fn mutate(rng: &mut Rng, toks: &mut Vec<TokenTree>, donors: &[Vec<TokenTree>], depth: usize) {
    if toks.is_empty() {
        toks.extend(parse(*rng.pick(WORDS)));
        return;
    }
    let groups: Vec<usize> = (0..toks.len())
        .filter(|&k| matches!(toks[k], TokenTree::Group(_)))
        .collect();
    if !groups.is_empty() && depth < 4 && rng.chance(45) {
        let k = *rng.pick(&groups);
        if let TokenTree::Group(g) = &toks[k] {
            let mut inner: Vec<TokenTree> = g.stream().into_iter().collect();
            mutate(rng, &mut inner, donors, depth + 1);
            let mut ng = Group::new(g.delimiter(), inner.into_iter().collect());
            ng.set_span(g.span());
            toks[k] = TokenTree::Group(ng);
        }
        return;
    }
    let n = toks.len();
    let k = rng.below(n);
    match rng.below(8) {
        0 => {
            toks.remove(k);
        }
        1 => {
            let t = toks[k].clone();
            toks.insert(k, t);
        }
        2 => toks.swap(k, rng.below(n)),
        3 | 4 => {
            let new: Vec<TokenTree> = parse(*rng.pick(WORDS)).into_iter().collect();
            toks.splice(k..k + 1, new);
        }
        5 => {
            let new: Vec<TokenTree> = parse(*rng.pick(WORDS)).into_iter().collect();
            toks.splice(k..k, new);
        }
        6 => {
            let d = rng.pick(donors);
            if !d.is_empty() {
                let a = rng.below(d.len());
                let b = (a + 1 + rng.below(8)).min(d.len());
                toks.splice(k..k, d[a..b].iter().cloned());
            }
        }
        _ => {
            let end = (k + 1 + rng.below(6)).min(n);
            toks.drain(k..end);
        }
    }
}

/// A random expression of the small grammar over the names in scope.
fn expr(rng: &mut Rng, names: &[&str], depth: usize) -> String {
    if depth == 0 || rng.chance(30) {
        return match rng.below(5) {
            0 => rng.pick(&["0", "1", "2", "1/3", "1e3", "0.5"]).to_string(),
            _ => rng.pick(names).to_string(),
        };
    }
    let a = expr(rng, names, depth - 1);
    let b = expr(rng, names, depth - 1);
    match rng.below(10) {
        0 => format!("{a} + {b}"),
        1 => format!("{a} - {b}"),
        2 => format!("{a} {b}"),
        3 => format!("{a} / ({b})"),
        4 => format!("({a})^{}", rng.below(5) as i32 - 2),
        5 => format!("{}({a})", rng.pick(&["sqrt", "exp", "ln", "tanh", "abs"])),
        6 => format!("{}({a}, {b})", rng.pick(&["max", "min"])),
        7 => format!("diff({a}, {})", rng.pick(names)),
        8 => format!("d_{} {}", rng.pick(&["i", "j"]), rng.pick(names)),
        _ => format!("-({a})"),
    }
}

/// A small random kernel: scalar fields and parameters, a few functions, intermediates and
/// outputs.
fn generated(rng: &mut Rng) -> TokenStream {
    let mut names: Vec<&str> = vec!["a", "b", "c", "p", "q", "pi"];
    let mut s = String::from(
        "pub struct G; fields { a, b, c (conformal_factor), h_ij (symmetric, metric) } params { p = -1/3, q }\n",
    );
    if rng.chance(30) {
        s.push_str(&format!(
            "fn f(x, y) = {};\n",
            expr(rng, &["x", "y", "p", "pi"], 3)
        ));
    }
    let lets = ["l0", "l1", "l2"];
    for l in lets.iter().take(rng.below(4)) {
        s.push_str(&format!("let {l} = {};\n", expr(rng, &names, 3)));
        names.push(l);
    }
    for o in 0..1 + rng.below(2) {
        let rhs = match rng.below(6) {
            0 => format!("gamma_ij gamma^ij + {}", expr(rng, &names, 2)),
            1 => format!("h^ij d_i a d_j b + {}", expr(rng, &names, 2)),
            _ => expr(rng, &names, 4),
        };
        s.push_str(&format!("O{o} = {rhs};\n"));
    }
    parse(&s)
}

fn main() {
    let mut args = std::env::args().skip(1);
    let inputs: u64 = args
        .next()
        .map_or(1_000_000, |a| a.parse().expect("INPUTS"));
    let seed: u64 = args.next().map_or(1, |a| a.parse().expect("SEED"));
    assert!(
        std::env::var_os("GR_KERNEL_DUMP_DIR").is_none(),
        "unset GR_KERNEL_DUMP_DIR: the pipeline would write every kernel"
    );
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/corpus");
    // (file name, text length, tokens)
    let mut seeds: Vec<(String, usize, Vec<TokenTree>)> = std::fs::read_dir(dir)
        .expect("corpus/")
        .map(|e| {
            let p = e.expect("corpus entry").path();
            let text = std::fs::read_to_string(&p).expect("seed");
            let toks = parse(&text).into_iter().collect();
            let name = p.file_name().map(|n| n.to_string_lossy().into_owned());
            (name.unwrap_or_default(), text.len(), toks)
        })
        .collect();
    seeds.sort_by(|a, b| a.0.cmp(&b.0));
    // The large kernels (a Ricci tensor: thousands of nodes) are mutated less often.
    let (large, small): (Vec<_>, Vec<_>) = seeds.iter().partition(|s| s.1 > 400);
    let donors: Vec<Vec<TokenTree>> = seeds.iter().map(|s| s.2.clone()).collect();
    let mut rng = Rng(seed);
    let (mut ok, mut errors) = (0u64, 0u64);
    let start = Instant::now();
    for i in 0..inputs {
        let input: TokenStream = match rng.below(100) {
            0 => rng.pick(&large).2.iter().cloned().collect(),
            1 | 2 => {
                let mut t = rng.pick(&large).2.clone();
                mutate(&mut rng, &mut t, &donors, 0);
                t.into_iter().collect()
            }
            3..=30 => generated(&mut rng),
            _ => {
                let mut t = rng.pick(&small).2.clone();
                for _ in 0..1 + rng.below(3) {
                    mutate(&mut rng, &mut t, &donors, 0);
                }
                t.into_iter().collect()
            }
        };
        let text = input.to_string();
        // The front end on every input; the whole pipeline (adjoint, Rust and WGSL emission:
        // some 20 times the front end's time) on one in 64.
        let whole = rng.below(64) == 0;
        let run = || {
            if whole {
                pipeline::generate(input).map(drop)
            } else {
                pipeline::front_end(input).map(drop)
            }
        };
        match panic::catch_unwind(AssertUnwindSafe(run)) {
            Ok(Ok(())) => ok += 1,
            Ok(Err(_)) => errors += 1,
            Err(e) => {
                let msg = e
                    .downcast_ref::<String>()
                    .cloned()
                    .or_else(|| e.downcast_ref::<&str>().map(|s| s.to_string()))
                    .unwrap_or_default();
                eprintln!("panic at input {i}: {msg}\ninput:\n{text}");
                std::process::exit(1);
            }
        }
        if (i + 1) % 100_000 == 0 {
            eprintln!(
                "{} inputs, {ok} kernels, {errors} DSL errors, {:.1} s",
                i + 1,
                start.elapsed().as_secs_f64()
            );
        }
    }
    println!(
        "{inputs} inputs (seed {seed}): {ok} kernels, {errors} DSL errors, no panic, {:.1} s",
        start.elapsed().as_secs_f64()
    );
}
