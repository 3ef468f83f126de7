//! Speed of `gr evolve`'s RK4 step (GRTeclyn's CCZ4 equations, boundaries and fixes) and of
//! the gradient through steps, side by side in one run, with 1 and 2 threads:
//!
//! * GRTeclyn's regression problem (`grteclyn/regression/params_test.txt`: 32 × 32 × 16 cells
//!   in boxes of 16³, Sommerfeld and reflective faces);
//! * the anchor the issue gives for GRTeclyn, `bbh_amr`'s parameters with `max_level = 0` (48 ×
//!   48 × 24 cells, boxes of 24³), whose RK4 step GRTeclyn takes in 0.67 s on one MPI rank
//!   (8.2e4 cell-steps/s) and 0.31 s on two (1.8e5) on this machine kind;
//! * a single puncture on 64³ cells (octant symmetry, boxes of 32³);
//! * the gradient of a function of the state after 4 steps (reverse mode, a checkpoint every
//!   2 steps, and every 4: all steps recorded on the way forward) against the 4 steps, on the
//!   regression problem.
//!
//! `cargo bench --bench evolve` prints the machine, the SIMD path and a table (best of 3).

use std::path::Path;
use std::time::Duration;

use gr::core::evolve::Evolution;
use gr::core::parmparse::ParmParse;
use gr::examples::evolve::EvolveConfig;

mod common;
use common::best_of;

const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data/grteclyn/");

/// The single puncture: M = 1 at the origin, octant symmetry, 64³ cells of M/4.
const PUNCTURE: &str = "massA = 1\ncenter = 0 0 0\nN_full = 128\nL_full = 32\nmax_grid_size = 32
isPeriodic = 0 0 0\nlo_boundary = 2 2 2\nhi_boundary = 1 1 1
nonzero_asymptotic_vars = chi h11 h22 h33 lapse\nnonzero_asymptotic_values = 1 1 1 1 1
sigma = 0.3";

/// The evolution of a parameter file of the shared data (or of `PUNCTURE` for an empty
/// name) with `extra` definitions appended.
fn evolution(file: &str, extra: &str) -> Evolution {
    let text = if file.is_empty() {
        PUNCTURE.to_string()
    } else {
        std::fs::read_to_string(Path::new(DATA).join(file)).unwrap()
    };
    let pp = ParmParse::parse(&format!("{text}\n{extra}\n"), Path::new(file)).unwrap();
    let config = EvolveConfig::from_params(&pp, true).unwrap();
    let setup = config.setup().unwrap();
    Evolution::from_initial_data(setup, config.binary.as_ref().unwrap()).unwrap()
}

fn pool(threads: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap()
}

fn per_step(threads: usize, e: &Evolution, steps: usize) -> Duration {
    let mut e = e.clone();
    e.step().unwrap();
    let (wall, _) = pool(threads).install(|| {
        best_of(3, &mut || {
            for _ in 0..steps {
                e.step().unwrap();
            }
        })
    });
    wall / steps as u32
}

fn main() {
    println!("{}", gr::core::simd::machine_line().unwrap());
    let cases = [
        (
            "regression 32x32x16",
            evolution("regression/params_test.txt", ""),
            4,
        ),
        (
            "bbh_amr level 0, 48x48x24",
            evolution("bbh_amr/m0.4884/params.txt", "max_level = 0"),
            2,
        ),
        ("single puncture 64^3", evolution("", ""), 1),
    ];
    println!(
        "{:<28} {:>8} {:>12} {:>10} {:>15}",
        "problem", "threads", "s per step", "steps/s", "cell-steps/s"
    );
    for (name, e, steps) in &cases {
        let cells = e.setup().grid.n_cells() as f64;
        for threads in [1, 2] {
            let t = per_step(threads, e, *steps).as_secs_f64();
            println!(
                "{name:<28} {threads:>8} {t:>12.4} {:>10.3} {:>15.3e}",
                1.0 / t,
                cells / t
            );
        }
    }
    let e = &cases[0].1;
    for (threads, every) in [(1, Some(2)), (2, Some(2)), (1, Some(4)), (2, Some(4))] {
        let forward = per_step(threads, e, 4).as_secs_f64() * 4.0;
        let (wall, _) = pool(threads).install(|| {
            best_of(3, &mut || {
                let mut e = e.clone();
                e.gradient(4, Some(2), |e| Ok((0.0, e.state().clone())))
                    .unwrap();
            })
        });
        println!(
            "gradient of 4 steps (regression, {threads} thread(s), checkpoints every {} steps): {:.3} s, {:.2}x the 4 forward steps ({forward:.3} s)",
            every.unwrap_or(0),
            wall.as_secs_f64(),
            wall.as_secs_f64() / forward
        );
    }
}
