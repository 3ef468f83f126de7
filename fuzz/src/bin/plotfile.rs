//! A fuzz driver of the AMReX plotfile parsers of `gr-core` on stable Rust
//! (`gr_core::plotfile::{parse_header, parse_cell_h, parse_fab_header}`): it mutates a seed
//! corpus of real `Header`, `Cell_H` and FAB header lines written by GRTeclyn
//! (`corpus-plotfile/`, the file name's prefix `header-`, `cell_h-` or `fab-` picks the
//! parser) with a deterministic RNG — byte and line edits, awkward numbers and tokens,
//! splices of other seeds, truncation — and runs the parser on each, and all three on one
//! input in 16. Every input must give either a value or an error; a panic stops the run and
//! prints the input.
//!
//! `cargo run --release --bin plotfile -- [INPUTS] [SEED]` (defaults 1000000 and 1).

use std::panic::{self, AssertUnwindSafe};
use std::time::Instant;

use gr_core::plotfile;

#[path = "../rng.rs"]
mod rng;
use rng::Rng;

/// Text worth inserting: the formats' punctuation and keywords, and awkward numbers.
const WORDS: &[&str] = &[
    "(",
    ")",
    ",",
    " ",
    "\n",
    "\r\n",
    "\t",
    "0",
    "1",
    "2",
    "3",
    "8",
    "31",
    "-1",
    "+1",
    "-0",
    "0.5",
    "1e-300",
    "1e400",
    "-1e400",
    "nan",
    "inf",
    "-inf",
    "2147483647",
    "2147483648",
    "-2147483648",
    "-2147483649",
    "4294967296",
    "9223372036854775807",
    "-9223372036854775808",
    "18446744073709551615",
    "18446744073709551616",
    "99999999999999999999999",
    "FAB ",
    "FAB:",
    "FabOnDisk:",
    "FabOnDisk: Cell_D_00000 0",
    "Cell_D_00000",
    "../Cell_D_00000",
    "/etc/passwd",
    "Level_0/Cell",
    "../Level_0",
    "HyperCLaw-V1.1",
    "(8, (64 11 52 0 1 12 0 1023))",
    "(4, (32 8 23 0 1 9 0 127))",
    "(8, (8 7 6 5 4 3 2 1))",
    "(8, (1 2 3 4 5 6 7 8))",
    "(4, (1 2 3 4))",
    "(4, (4 3 2 1))",
    "((0,0,0) (15,15,15) (0,0,0))",
    "((0,0,0) (15,15,15) (1,1,1))",
    "((5,5,5) (0,0,0) (0,0,0))",
    "((-2147483648,0,0) (2147483647,2147483647,2147483647) (0,0,0))",
    "(1,1,1)",
    "(0 0",
    "4,31",
    "0,0",
    "1.5e+00,",
    "((((((((((",
    "))))))",
    "é",
    "\u{0}",
    "\u{feff}",
];

/// Which parser a seed is for.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Kind {
    Header,
    CellH,
    Fab,
}

/// Byte offsets of the starts of the lines of `b`.
fn line_starts(b: &[u8]) -> Vec<usize> {
    std::iter::once(0)
        .chain(
            b.iter()
                .enumerate()
                .filter(|(_, &c)| c == b'\n')
                .map(|(i, _)| i + 1),
        )
        .filter(|&i| i < b.len())
        .collect()
}

/// The range of the `k`-th run of ASCII digits (with a leading '-') in `b`, if any.
fn number_at(b: &[u8], from: usize) -> Option<(usize, usize)> {
    let start = (from..b.len()).find(|&i| b[i].is_ascii_digit())?;
    let start = if start > 0 && b[start - 1] == b'-' {
        start - 1
    } else {
        start
    };
    let end = (start + 1..b.len())
        .find(|&i| !b[i].is_ascii_digit() && b[i] != b'.' && b[i] != b'e')
        .unwrap_or(b.len());
    Some((start, end))
}

/// One random edit of `b`.
fn mutate(rng: &mut Rng, b: &mut Vec<u8>, donors: &[Vec<u8>]) {
    if b.is_empty() {
        b.extend_from_slice(rng.pick(WORDS).as_bytes());
        return;
    }
    let n = b.len();
    let k = rng.below(n);
    match rng.below(12) {
        // Replace a number by an awkward one.
        0..=2 => {
            if let Some((s, e)) = number_at(b, k) {
                let w = rng.pick(&WORDS[7..33]).as_bytes();
                b.splice(s..e, w.iter().copied());
            }
        }
        // Insert a word.
        3 | 4 => {
            let w = rng.pick(WORDS).as_bytes();
            b.splice(k..k, w.iter().copied());
        }
        // Delete a few bytes.
        5 => {
            let end = (k + 1 + rng.below(8)).min(n);
            b.drain(k..end);
        }
        // Overwrite a byte.
        6 => b[k] = rng.next() as u8,
        // Delete, duplicate or swap lines.
        7 | 8 => {
            let starts = line_starts(b);
            let i = rng.below(starts.len());
            let (s, e) = (starts[i], starts.get(i + 1).copied().unwrap_or(n));
            let line = b[s..e].to_vec();
            match rng.below(3) {
                0 => {
                    b.drain(s..e);
                }
                1 => {
                    b.splice(s..s, line);
                }
                _ => {
                    let j = rng.below(starts.len());
                    let (s2, e2) = (starts[j], starts.get(j + 1).copied().unwrap_or(n));
                    if e <= s2 {
                        let other = b[s2..e2].to_vec();
                        b.splice(s2..e2, line);
                        b.splice(s..e, other);
                    }
                }
            }
        }
        // Splice in a piece of another seed.
        9 => {
            let d = rng.pick(donors);
            if !d.is_empty() {
                let a = rng.below(d.len());
                let e = (a + 1 + rng.below(64)).min(d.len());
                b.splice(k..k, d[a..e].iter().copied());
            }
        }
        // Truncate.
        10 => b.truncate(k),
        // Repeat a piece many times (long lines, many boxes).
        _ => {
            let e = (k + 1 + rng.below(32)).min(n);
            let piece = b[k..e].to_vec();
            for _ in 0..1 + rng.below(64) {
                b.splice(k..k, piece.iter().copied());
            }
        }
    }
}

/// Runs a parser; `Ok(true)` if it accepted the input.
fn parse(kind: Kind, input: &[u8]) -> Result<bool, String> {
    let run = || match kind {
        Kind::Header => plotfile::parse_header(&String::from_utf8_lossy(input)).is_ok(),
        Kind::CellH => plotfile::parse_cell_h(&String::from_utf8_lossy(input)).is_ok(),
        Kind::Fab => plotfile::parse_fab_header(input).is_ok(),
    };
    panic::catch_unwind(AssertUnwindSafe(run)).map_err(|e| {
        e.downcast_ref::<String>()
            .cloned()
            .or_else(|| e.downcast_ref::<&str>().map(|s| s.to_string()))
            .unwrap_or_default()
    })
}

fn main() {
    let mut args = std::env::args().skip(1);
    let inputs: u64 = args
        .next()
        .map_or(1_000_000, |a| a.parse().expect("INPUTS"));
    let seed: u64 = args.next().map_or(1, |a| a.parse().expect("SEED"));
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/corpus-plotfile");
    let mut seeds: Vec<(String, Kind, Vec<u8>)> = std::fs::read_dir(dir)
        .expect("corpus-plotfile/")
        .filter_map(|e| {
            let p = e.expect("corpus entry").path();
            let name = p.file_name()?.to_string_lossy().into_owned();
            let kind = if name.starts_with("header-") {
                Kind::Header
            } else if name.starts_with("cell_h-") {
                Kind::CellH
            } else if name.starts_with("fab-") {
                Kind::Fab
            } else {
                return None;
            };
            Some((name, kind, std::fs::read(&p).expect("seed")))
        })
        .collect();
    seeds.sort_by(|a, b| a.0.cmp(&b.0));
    // Every seed parses: the mutations start from valid files.
    for (name, kind, bytes) in &seeds {
        assert_eq!(parse(*kind, bytes), Ok(true), "seed {name} does not parse");
    }
    let donors: Vec<Vec<u8>> = seeds.iter().map(|s| s.2.clone()).collect();
    let mut rng = Rng(seed);
    // (accepted, rejected) per parser: Header, Cell_H, FAB header.
    let mut counts = [(0_u64, 0_u64); 3];
    let start = Instant::now();
    for i in 0..inputs {
        let (_, kind, bytes) = rng.pick(&seeds);
        let mut input = bytes.clone();
        let edits = if rng.chance(60) { 1 } else { 2 + rng.below(6) };
        for _ in 0..edits {
            mutate(&mut rng, &mut input, &donors);
        }
        let kinds: &[Kind] = if rng.below(16) == 0 {
            &[Kind::Header, Kind::CellH, Kind::Fab]
        } else {
            std::slice::from_ref(kind)
        };
        for &k in kinds {
            match parse(k, &input) {
                Ok(ok) => {
                    let c = &mut counts[k as usize];
                    if ok {
                        c.0 += 1;
                    } else {
                        c.1 += 1;
                    }
                }
                Err(msg) => {
                    eprintln!(
                        "panic at input {i}: {msg}\ninput ({} bytes):\n{}",
                        input.len(),
                        String::from_utf8_lossy(&input)
                    );
                    std::process::exit(1);
                }
            }
        }
        if (i + 1) % 100_000 == 0 {
            eprintln!("{} inputs, {:.1} s", i + 1, start.elapsed().as_secs_f64());
        }
    }
    let [h, c, f] = counts;
    println!(
        "{inputs} inputs (seed {seed}): Header {} parsed / {} rejected, Cell_H {} / {}, FAB header {} / {}, no panic, {:.1} s",
        h.0,
        h.1,
        c.0,
        c.1,
        f.0,
        f.1,
        start.elapsed().as_secs_f64()
    );
}
