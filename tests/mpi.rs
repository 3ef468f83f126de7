//! `gr` under `mpirun` (feature `mpi`): training, evolution and a failing rank on 1, 2 and 4
//! ranks (`--oversubscribe` on a machine with fewer cores) give the same bits as one rank.

#[path = "common/cli.rs"]
mod cli_support;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

use cli_support::*;

/// `mpirun -n RANKS gr ARGS` (allowed as root, as in CI containers).
fn mpirun_command(ranks: usize, args: &[&str]) -> Command {
    let mut c = Command::new("mpirun");
    c.args(["--oversubscribe", "-n", &ranks.to_string()])
        .arg(env!("CARGO_BIN_EXE_gr"))
        .args(args)
        .env("OMPI_ALLOW_RUN_AS_ROOT", "1")
        .env("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1");
    c
}

fn mpirun(ranks: usize, args: &[&str]) -> Output {
    mpirun_command(ranks, args)
        .output()
        .expect("cannot run mpirun (Debian: openmpi-bin)")
}

fn assert_success(o: &Output) {
    assert!(o.status.success(), "{}\n{}", stdout(o), stderr(o));
}

/// A small training run: 4 boxes, batches of 3 (so each step's boxes change), every phase.
fn tiny_training(dir: &Path, gr_steps: usize) -> PathBuf {
    let p = dir.join("tiny.toml");
    std::fs::write(
        &p,
        format!(
            "seed = 3\n[data.region]\nbox_size = 12\nboxes = [2, 2, 1]\n\
             [model]\nhidden = 4\nhidden_layers = 0\nscale = 1e-6\n\
             [train]\nl1_steps = 2\nlabelled_boxes = 2\ngr_steps = {gr_steps}\nlbfgs_steps = 1\n\
             lbfgs_iterations = 2\nbatch = 3\ncheckpoint_every = 2\n\
             [eval]\nmasses = [0.4884, 0.5884, 0.6884]\nprojection_iterations = 2\n"
        ),
    )
    .unwrap();
    p
}

/// `metrics.csv` without the wall-time column.
fn metrics(run: &Path) -> String {
    std::fs::read_to_string(run.join("metrics.csv"))
        .unwrap()
        .lines()
        .map(|l| l.rsplit_once(',').unwrap().0.to_string() + "\n")
        .collect()
}

/// The tensors of a run's checkpoint, by name.
fn checkpoint(run: &Path) -> Vec<(String, Vec<f64>)> {
    let f = gr::nn::safetensors::load(&run.join("checkpoint.safetensors")).unwrap();
    let mut t: Vec<(String, Vec<f64>)> = f
        .tensors
        .into_iter()
        .map(|(n, a)| (n, a.iter().copied().collect()))
        .collect();
    t.sort_by(|a, b| a.0.cmp(&b.0));
    t
}

fn bytes(p: &Path) -> Vec<u8> {
    std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

#[test]
fn training_gives_the_same_bits_on_1_2_and_4_ranks() {
    let dir = scratch("train");
    let config = tiny_training(&dir, 3);
    let runs: Vec<PathBuf> = [1, 2, 4]
        .iter()
        .map(|&r| {
            let out = dir.join(format!("ranks{r}"));
            let o = mpirun(
                r,
                &["sr", "train", "--config", s(&config), "--out", s(&out)],
            );
            assert_success(&o);
            assert!(
                stdout(&o).contains(&format!("ranks: {r};")),
                "{}",
                stdout(&o)
            );
            out
        })
        .collect();
    for run in &runs[1..] {
        assert_eq!(metrics(&runs[0]), metrics(run), "{}", run.display());
        assert!(bytes(&runs[0].join("model.safetensors")) == bytes(&run.join("model.safetensors")));
        // The evaluation after training, its masses split over the ranks.
        assert_eq!(
            bytes(&runs[0].join("eval.csv")),
            bytes(&run.join("eval.csv"))
        );
        // The checkpoints (parameters and optimiser states; their metadata name the folder).
        let (a, b) = (checkpoint(&runs[0]), checkpoint(run));
        assert_eq!(a.len(), b.len());
        for ((n, x), (m, y)) in a.iter().zip(&b) {
            assert_eq!(n, m);
            assert!(
                x.iter().zip(y).all(|(u, v)| u.to_bits() == v.to_bits()),
                "{n}"
            );
        }
    }
    // The steps did something.
    assert_eq!(metrics(&runs[0]).lines().count(), 7);
    // `gr sr eval` of the trained model on 2 ranks writes the same table.
    let again = dir.join("again");
    std::fs::create_dir_all(&again).unwrap();
    for f in ["config.toml", "model.safetensors"] {
        std::fs::copy(runs[0].join(f), again.join(f)).unwrap();
    }
    assert_success(&mpirun(2, &["sr", "eval", "--model", s(&again)]));
    assert_eq!(
        bytes(&runs[0].join("eval.csv")),
        bytes(&again.join("eval.csv"))
    );
    // `gr sr apply` of it to the 2 boxes of the shared random state, split over 2 and 4
    // ranks (two without a box): the report and the corrected file of one rank.
    let input = random_state();
    let apply = |ranks: usize, project: &str| {
        let file = dir.join(format!("applied{ranks}.dat"));
        let args = [
            "sr",
            "apply",
            "--model",
            s(&runs[0]),
            s(&input),
            "--dx",
            "0.0625",
            "-o",
            s(&file),
            "--project",
            project,
        ];
        let o = if ranks == 0 {
            gr(&args)
        } else {
            mpirun(ranks, &args)
        };
        (o, file)
    };
    let (one, one_file) = apply(0, "0");
    let one = report(&one);
    assert!(one.contains("L_GR: interpolation"), "{one}");
    for r in [2, 4] {
        let (o, file) = apply(r, "0");
        assert_eq!(report(&o), one, "{r} ranks");
        assert!(bytes(&file) == bytes(&one_file), "{r} ranks");
    }
    // Its projection is one L-BFGS over all boxes: one rank only.
    let (o, _) = apply(2, "2");
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("runs on one rank"), "{}", stderr(&o));
}

#[test]
fn a_killed_rank_ends_the_job_and_the_checkpoint_resumes_on_other_ranks() {
    let dir = scratch("killed");
    let config = tiny_training(&dir, 200);
    let whole = dir.join("whole");
    assert_success(&mpirun(
        1,
        &["sr", "train", "--config", s(&config), "--out", s(&whole)],
    ));

    // Two ranks, one of them killed once a checkpoint exists.
    let parts = dir.join("parts");
    let job = mpirun_command(
        2,
        &["sr", "train", "--config", s(&config), "--out", s(&parts)],
    )
    .stdout(std::process::Stdio::null())
    .stderr(std::process::Stdio::piped())
    .spawn()
    .unwrap();
    let start = Instant::now();
    while !parts.join("checkpoint.safetensors").is_file() {
        assert!(start.elapsed() < Duration::from_secs(120), "no checkpoint");
        std::thread::sleep(Duration::from_millis(20));
    }
    let ranks = Command::new("pgrep")
        .args(["-P", &job.id().to_string()])
        .output()
        .unwrap();
    let pids = String::from_utf8_lossy(&ranks.stdout).into_owned();
    let victim = pids.lines().last().expect("the ranks' processes");
    assert!(Command::new("kill")
        .args(["-9", victim])
        .status()
        .unwrap()
        .success());
    let o = job.wait_with_output().unwrap();
    assert!(!o.status.success());
    let err = stderr(&o);
    assert!(err.contains("signal 9") || err.contains("Killed"), "{err}");
    // The last checkpoint is intact: resumed on 4 ranks, the run ends as the uninterrupted one.
    let o = mpirun(
        4,
        &[
            "sr",
            "train",
            "--config",
            s(&config),
            "--out",
            s(&parts),
            "--resume",
        ],
    );
    assert_success(&o);
    assert_eq!(metrics(&whole), metrics(&parts));
    assert!(bytes(&whole.join("model.safetensors")) == bytes(&parts.join("model.safetensors")));
}

/// GRTeclyn's regression test (4 boxes of 16³), with a checkpoint every 4 steps.
fn regression_params(dir: &Path, extra: &str) -> PathBuf {
    let text =
        std::fs::read_to_string(data_dir().join("grteclyn/regression/params_test.txt")).unwrap();
    let p = dir.join("params.txt");
    std::fs::write(&p, format!("{text}\namr.check_int = 4\n{extra}\n")).unwrap();
    p
}

#[test]
fn evolution_gives_the_same_bits_on_1_2_and_4_ranks() {
    let dir = scratch("evolve");
    let p = regression_params(&dir, "");
    let runs: Vec<PathBuf> = [1, 2, 4]
        .iter()
        .map(|&r| {
            let out = dir.join(format!("ranks{r}"));
            assert_success(&mpirun(r, &["evolve", "-q", s(&p), "-o", s(&out)]));
            out
        })
        .collect();
    // Each rank wrote its own FAB file.
    assert!(runs[2].join("plt00008/Level_0/Cell_D_00003").is_file());
    for run in &runs[1..] {
        for f in ["plt00000", "plt00008", "chk00004", "chk00008"] {
            assert_same_values(&runs[0].join(f), &run.join(f));
        }
        assert_eq!(
            bytes(&runs[0].join("constraint_norms.csv")),
            bytes(&run.join("constraint_norms.csv"))
        );
    }
    // A start from GRTeclyn's plotfile and from its HDF5 file, each of 4 ranks reading the
    // patches of its boxes.
    for (name, from) in [
        ("plt", "regression/plt00000"),
        ("h5", "chombo_hdf5/binarybh_amr_plt00008.h5"),
    ] {
        let from = data_dir().join("grteclyn").join(from);
        let started: Vec<PathBuf> = [1, 4]
            .iter()
            .map(|&r| {
                let out = dir.join(format!("from_{name}{r}"));
                let args = [
                    "evolve",
                    "-q",
                    s(&p),
                    "--from",
                    s(&from),
                    "--max-steps",
                    "10",
                    "-o",
                    s(&out),
                ];
                assert_success(&mpirun(r, &args));
                out
            })
            .collect();
        assert_same_values(&started[0].join("plt00010"), &started[1].join("plt00010"));
    }
    // A checkpoint of 2 ranks resumes on 4 and on 1.
    for r in [4, 1] {
        let resumed = dir.join(format!("resumed{r}"));
        std::fs::create_dir_all(&resumed).unwrap();
        let chk = resumed.join("chk00004");
        std::fs::create_dir_all(chk.join("Level_0")).unwrap();
        for f in [
            "Header",
            "Level_0/Cell_H",
            "Level_0/Cell_D_00000",
            "Level_0/Cell_D_00001",
        ] {
            std::fs::copy(runs[1].join("chk00004").join(f), chk.join(f)).unwrap();
        }
        assert_success(&mpirun(
            r,
            &["evolve", "-q", s(&p), "-o", s(&resumed), "--resume"],
        ));
        assert_same_values(&runs[0].join("plt00008"), &resumed.join("plt00008"));
    }
}

/// The report of a run but its timing, thread, device and output-path lines (the threads per
/// rank and the paths differ).
fn report(o: &Output) -> String {
    assert_success(o);
    stdout(o)
        .lines()
        .filter(|l| {
            !["time:", "threads:", "device:", "kernel:", "wrote ", "read:"]
                .iter()
                .any(|p| l.starts_with(p))
        })
        .map(|l| format!("{l}\n"))
        .collect()
}

/// `gr COMMAND` on the shared random state (2 boxes) writing `OUT_FLAG FILE`, on 1, 2 and 4
/// ranks (two ranks without a box): the report and the file are those of a run without
/// mpirun. Returns that run's report.
fn assert_split_is_one_rank(name: &str, command: &str, out_flag: &str) -> String {
    let dir = scratch(name);
    let input = random_state();
    let run = |ranks: usize| {
        let file = dir.join(format!("ranks{ranks}.npy"));
        let args = [
            command,
            s(&input),
            "--dx",
            "0.0625",
            "--box-size",
            "16",
            out_flag,
            s(&file),
        ];
        let o = if ranks == 0 {
            gr(&args)
        } else {
            mpirun(ranks, &args)
        };
        (report(&o), bytes(&file))
    };
    let one = run(0);
    for r in [1, 2, 4] {
        let split = run(r);
        assert_eq!(split.0, one.0, "{command}, {r} ranks");
        assert!(
            split.1 == one.1,
            "{command}: the {out_flag} file of {r} ranks"
        );
    }
    one.0
}

#[test]
fn the_loss_and_its_gradient_of_boxes_split_over_ranks_are_those_of_one_rank() {
    let one = assert_split_is_one_rank("loss", "loss", "--grad-out");
    assert!(one.contains("total: L = "), "{one}");
    // Without the gradient (the sums of the forward kernel), the report of one rank too.
    let input = random_state();
    let args = ["loss", s(&input), "--dx", "0.0625", "--box-size", "16"];
    let one = report(&gr(&args));
    for r in [2, 4] {
        assert_eq!(report(&mpirun(r, &args)), one, "{r} ranks");
    }
}

#[test]
fn the_constraints_of_boxes_split_over_ranks_are_those_of_one_rank() {
    let one = assert_split_is_one_rank("constraints", "constraints", "-o");
    assert!(one.contains("all"), "{one}");
}

/// `gr constraints -o` and `gr loss` on GRTeclyn's two-level regression plotfile, each
/// level's boxes split over 2 and 4 ranks: the reports and the written levels are those of
/// one rank.
#[test]
fn constraints_and_loss_on_levels_split_over_ranks_are_those_of_one_rank() {
    let dir = scratch("levels");
    let input = data_dir().join("grteclyn/regression_amr/plt00008");
    let constraints = |ranks: usize| {
        let out = dir.join(format!("constraints{ranks}"));
        let args = ["constraints", s(&input), "-o", s(&out)];
        let o = if ranks == 0 {
            gr(&args)
        } else {
            mpirun(ranks, &args)
        };
        (report(&o), out)
    };
    let (one, one_out) = constraints(0);
    assert!(one.contains("2 level(s)"), "{one}");
    for r in [2, 4] {
        let (text, out) = constraints(r);
        assert_eq!(text, one, "{r} ranks");
        assert_same_values(&one_out, &out);
    }
    let args = ["loss", s(&input), "--box-size", "8", "--fill-from-coarse"];
    let one = report(&gr(&args));
    assert!(one.contains("156 of 320"), "{one}");
    for r in [2, 4] {
        assert_eq!(report(&mpirun(r, &args)), one, "{r} ranks");
    }
}

#[test]
fn uneven_shards_of_a_larger_grid_give_the_same_bits() {
    // 112 x 32 x 32 cells in 28 boxes of 16³ (7 along x): 10, 9 and 9 boxes on 3 ranks (a
    // deeper tree of norms, ranges that end inside a layer of boxes), and boxes whose ghost
    // cells are all on their rank, computed while the others' are exchanged.
    let dir = scratch("evolve_uneven");
    let text =
        std::fs::read_to_string(data_dir().join("grteclyn/regression/params_test.txt")).unwrap();
    let text = text
        .replace("N_full = 32", "N1_full = 112\nN2_full = 32\nN3_full = 64")
        .replace("L_full = 8", "L_full = 56");
    let p = dir.join("params.txt");
    std::fs::write(
        &p,
        format!("{text}\nmax_steps = 2\namr.plot_int = 2\nplot_interval = 2\n"),
    )
    .unwrap();
    let (one, three) = (dir.join("one"), dir.join("three"));
    assert_success(&mpirun(1, &["evolve", "-q", s(&p), "-o", s(&one)]));
    let o = mpirun(3, &["evolve", "-q", s(&p), "-o", s(&three)]);
    assert!(
        report(&o).contains(
            "3 ranks: boxes per rank 10 9 9, of which with ghost cells from other ranks 6 9 5"
        ),
        "{}",
        stdout(&o)
    );
    // The parameter file's warnings once, not once per rank.
    assert_eq!(stderr(&o).matches("verbosity: ignored").count(), 1);
    assert_same_values(&one.join("plt00002"), &three.join("plt00002"));
    assert_eq!(
        bytes(&one.join("constraint_norms.csv")),
        bytes(&three.join("constraint_norms.csv"))
    );
}

#[test]
fn a_rank_that_fails_ends_the_job_with_its_message() {
    let dir = scratch("nan");
    // κ1 = 1e300 overflows the damping terms within a few steps.
    let p = regression_params(&dir, "amr.check_int = 1\nkappa1 = 1e300");
    let o = mpirun(2, &["evolve", "-q", s(&p), "-o", s(&dir)]);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("of 2: error: gr evolve"), "{err}");
    assert!(err.contains("non-finite value"), "{err}");
    assert_checkpoint_before_failure(&dir, &err);
    // A command that does not split its work refuses to run on several ranks.
    let o = mpirun(2, &["demo", "--out-dir", s(&dir)]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("runs on one rank"), "{}", stderr(&o));
}
