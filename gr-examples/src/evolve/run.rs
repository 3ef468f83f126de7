//! The run loop of `gr evolve`: initial state, steps with a progress bar, plotfiles,
//! checkpoints, the constraint norms (CSV and PNG) and `--resume`.
//!
//! On several ranks ([`Comm`], `mpirun -n R gr evolve`) the grid's boxes are split over the
//! ranks ([`Evolution::distribute`]): the states, plotfiles and checkpoints (each rank its
//! own FAB file, rank 0 the headers) and the norms are bit for bit those of one rank, and a
//! checkpoint resumes with any number of ranks.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use gr_core::ccz4::{self, Ricci, CONSTRAINT_NAMES};
use gr_core::evolve::Evolution;
use gr_core::parallel::{tree_sum, Comm};
use gr_core::{grtl, plotfile, GrError, Hierarchy, IndexBox, CCZ4_VARS};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use ndarray::{s, Axis};

use super::config::EvolveConfig;
use super::EvolveError;
use crate::cli::files::{read_level0_covering, read_levels_file, Format};
use crate::sr::plot::{training_curves, Series};

/// The name of the constraint-norm table in the output folder.
pub const NORMS_CSV: &str = "constraint_norms.csv";
/// The name of the plot of the constraint norms in the output folder.
pub const NORMS_PNG: &str = "constraint_norms.png";

/// Where the state starts from.
#[derive(Clone, Debug, PartialEq)]
pub enum Start {
    /// The parameter file's initial data (`BinaryBH`).
    InitialData,
    /// Level 0 of a plotfile or a Chombo HDF5 file (`.h5`, `.hdf5`; its time and step too),
    /// or the evolution's own boxes in a GRTL box file (`.dat`, [`state_from_dat`]; at t = 0).
    From(PathBuf),
    /// The newest checkpoint of the output folder.
    Resume,
}

/// The constraint norms of one state: step, time, then for H, M1, M2, M3 the L2 norm
/// (`sqrt(mean(x²))` over the valid cells) and the max |x|.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Norms {
    /// The step.
    pub step: u64,
    /// The time.
    pub time: f64,
    /// `[L2, max]` of Ham, Mom1, Mom2, Mom3.
    pub values: [[f64; 2]; 4],
}

/// What a finished run did.
#[derive(Clone, Debug)]
pub struct Summary {
    /// Steps taken by this run.
    pub steps: u64,
    /// The final time.
    pub time: f64,
    /// Wall-clock seconds of the steps (not the output).
    pub step_seconds: f64,
    /// Cells of the grid.
    pub cells: usize,
    /// The norms of the final state.
    pub last: Option<Norms>,
    /// The files written (plotfiles, checkpoints, the CSV and the PNG).
    pub written: Vec<PathBuf>,
}

/// The state with its ghosts filled and the constraints H, M_i at its valid cells, as the
/// variables of a one-level hierarchy (the 25 CCZ4 variables, then `Ham`, `Mom1..3`; the
/// rank's boxes), and the norms over every box (the squares summed per box, then over the
/// boxes in [`tree_sum`]'s tree, the same for any number of ranks). Collective.
fn with_constraints(evolution: &Evolution, comm: &Comm) -> Result<(Hierarchy, Norms), GrError> {
    let state = evolution.state_with_ghosts()?;
    let grid = evolution.setup().grid;
    let g = evolution.ghost();
    // The constraints read 2 ghosts: their interior is the valid cells plus one layer.
    let c = ccz4::constraints(&state, grid.dx, Ricci::Metric, 0.0)?;
    let m = grid.box_cells;
    let off = g - 2;
    let c = c.slice(s![.., .., off..off + m, off..off + m, off..off + m]);
    let first = evolution.boxes().start;
    let squares = tree_sum(comm, grid.n_boxes(), |b| {
        let x = c.index_axis(Axis(0), b - first);
        Ok::<_, GrError>(
            x.axis_iter(Axis(0))
                .map(|xk| xk.iter().map(|a| a * a).sum::<f64>())
                .collect(),
        )
    })?;
    let local_max: Vec<f64> = (0..4)
        .map(|k| {
            c.index_axis(Axis(1), k)
                .iter()
                .fold(0.0f64, |acc, a| acc.max(a.abs()))
        })
        .collect();
    let maxes = comm.all_gather(&local_max);
    let n = grid.n_cells() as f64;
    let mut values = [[0.0; 2]; 4];
    for (k, v) in values.iter_mut().enumerate() {
        v[0] = (squares[k] / n).sqrt();
        v[1] = maxes.iter().fold(0.0f64, |acc, r| acc.max(r[k]));
    }
    let mut h = evolution.to_hierarchy()?;
    for (patch, b) in h.levels[0].patches.iter_mut().zip(c.axis_iter(Axis(0))) {
        patch.data =
            ndarray::concatenate(Axis(0), &[patch.data.view(), b]).map_err(|e| GrError::Shape {
                what: "plotfile data with the constraints".into(),
                expected: "patches of the grid's boxes".into(),
                got: e.to_string(),
            })?;
    }
    h.vars
        .extend(CONSTRAINT_NAMES.iter().map(|s| s.to_string()));
    Ok((
        h,
        Norms {
            step: evolution.steps(),
            time: evolution.time(),
            values,
        },
    ))
}

/// The path of output `prefix` at `step` (`plt00008`).
fn numbered(dir: &Path, prefix: &str, step: u64) -> PathBuf {
    dir.join(format!("{prefix}{step:05}"))
}

/// The newest checkpoint `PREFIXNNNNN` in `dir` with a readable header.
fn newest_checkpoint(dir: &Path, prefix: &str) -> Option<PathBuf> {
    let entries = std::fs::read_dir(dir).ok()?;
    entries
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            let step: u64 = name.strip_prefix(prefix)?.parse().ok()?;
            e.path()
                .join("Header")
                .is_file()
                .then_some((step, e.path()))
        })
        .max_by_key(|(s, _)| *s)
        .map(|(_, p)| p)
}

/// Reads the norms written so far, keeping the rows up to `step` (a resumed run recomputes
/// the rest).
fn read_norms(path: &Path, step: u64) -> Vec<Norms> {
    let Ok(text) = std::fs::read_to_string(path) else {
        return Vec::new();
    };
    text.lines()
        .skip(1)
        .filter_map(|line| {
            let v: Vec<f64> = line
                .split(',')
                .map(|x| x.trim().parse().ok())
                .collect::<Option<_>>()?;
            (v.len() == 10).then(|| Norms {
                step: v[0] as u64,
                time: v[1],
                values: std::array::from_fn(|k| [v[2 + 2 * k], v[3 + 2 * k]]),
            })
        })
        .filter(|n| n.step <= step)
        .collect()
}

/// Writes the norms table (atomically).
fn write_norms(path: &Path, norms: &[Norms]) -> Result<(), GrError> {
    grtl::write_atomic(path, |w| {
        let io = |e| GrError::Io {
            path: path.to_path_buf(),
            source: e,
        };
        let mut header = String::from("step,time");
        for name in CONSTRAINT_NAMES {
            header.push_str(&format!(",L2_{name},max_{name}"));
        }
        writeln!(w, "{header}").map_err(io)?;
        for n in norms {
            let mut line = format!("{},{:e}", n.step, n.time);
            for [l2, max] in n.values {
                line.push_str(&format!(",{l2:e},{max:e}"));
            }
            writeln!(w, "{line}").map_err(io)?;
        }
        Ok(())
    })
}

/// Plots the L2 and max norms of H and M over time (log scale).
fn plot_norms(path: &Path, norms: &[Norms]) -> Result<(), EvolveError> {
    if norms.len() < 2 {
        return Ok(());
    }
    let series = |label: &str, f: &dyn Fn(&Norms) -> f64| Series {
        label: label.into(),
        points: norms.iter().map(|n| (n.time, f(n))).collect(),
    };
    let l2_mom = |n: &Norms| (1..4).map(|c| n.values[c][0].powi(2)).sum::<f64>().sqrt();
    let max_mom = |n: &Norms| (1..4).map(|c| n.values[c][1]).fold(0.0, f64::max);
    training_curves(
        path,
        "Constraint violation over the evolution",
        "time",
        "norm",
        &[
            series("L2 of H", &|n| n.values[0][0]),
            series("max |H|", &|n| n.values[0][1]),
            series("L2 of M = sqrt(sum of L2(M_i)^2)", &l2_mom),
            series("max over i of max |M_i|", &max_mom),
        ],
        true,
    )?;
    Ok(())
}

/// Runs `gr evolve`: `config` from the parameter file, the state from `start`, output in
/// `out_dir`, the norms every `norms_every` steps (0: only where a plotfile is written),
/// progress on stderr if `progress` (rank 0's), on the ranks of `comm` (module
/// documentation). Collective.
///
/// # Errors
/// [`EvolveError`] for a state that cannot be read, a step that fails (a NaN: the message
/// names the step, time, box, cell and variable; the checkpoints written so far are kept),
/// or output that cannot be written.
pub fn run(
    config: &EvolveConfig,
    start: &Start,
    out_dir: &Path,
    norms_every: u64,
    progress: bool,
    comm: &Comm,
    report: &mut dyn Write,
) -> Result<Summary, EvolveError> {
    std::fs::create_dir_all(out_dir).map_err(|e| EvolveError::Io {
        path: out_dir.to_path_buf(),
        source: e,
    })?;
    let setup = config.setup()?;
    let ghost = setup.rhs.kernel().info().ghost();
    let from_file = |path: &Path| -> Result<Evolution, EvolveError> {
        let read = |e| EvolveError::Read {
            path: path.to_path_buf(),
            source: e,
        };
        let format = Format::of_path(path);
        if format == Format::Dat {
            return state_from_dat(path, setup.clone())
                .and_then(|e| e.distribute(comm))
                .map_err(read);
        }
        let grid = &config.grid;
        if comm.is_parallel() {
            // Each rank reads the values of the patches that meet its boxes only.
            let mine = comm.shard(grid.n_boxes());
            let cover: Vec<IndexBox> = mine.clone().map(|b| grid.index_box(b)).collect();
            let h = read_level0_covering(path, format, &cover).map_err(read)?;
            let boxes = grid
                .boxes_from_level_in(&h, 0, ghost, &CCZ4_VARS, mine)
                .map_err(read)?;
            return Evolution::new_on(setup.clone(), boxes, h.time, h.levels[0].step, comm)
                .map_err(read);
        }
        let h = read_levels_file(path, format).map_err(read)?;
        let boxes = grid
            .boxes_from_level(&h, 0, ghost, &CCZ4_VARS)
            .map_err(read)?;
        Evolution::new(setup.clone(), boxes, h.time, h.levels[0].step)
            .and_then(|e| e.distribute(comm))
            .map_err(read)
    };
    let norms_path = out_dir.join(NORMS_CSV);
    let (mut evolution, mut norms) = match start {
        Start::InitialData => {
            let binary = config.binary.as_ref().ok_or_else(|| EvolveError::Start(format!(
                "{}: no initial data: the file has no massA/massB (BinaryBH); start from a plotfile with --from",
                config.path.display()
            )))?;
            (
                Evolution::from_initial_data_on(setup.clone(), binary, comm)?,
                Vec::new(),
            )
        }
        Start::From(path) => (from_file(path)?, Vec::new()),
        Start::Resume => {
            let chk = newest_checkpoint(out_dir, &config.check_prefix).ok_or_else(|| {
                EvolveError::Start(format!(
                    "--resume: no checkpoint {}NNNNN in {}",
                    config.check_prefix,
                    out_dir.display()
                ))
            })?;
            writeln!(report, "resuming from {}", chk.display()).map_err(EvolveError::Report)?;
            let e = from_file(&chk)?;
            let norms = read_norms(&norms_path, e.steps());
            (e, norms)
        }
    };
    if comm.is_parallel() {
        let mine = [
            evolution.boxes().len() as f64,
            evolution.boxes_with_halo() as f64,
        ];
        let all = comm.all_gather(&mine);
        let column = |i: usize| {
            all.iter()
                .map(|r| format!("{}", r[i]))
                .collect::<Vec<_>>()
                .join(" ")
        };
        writeln!(
            report,
            "{} ranks: boxes per rank {}, of which with ghost cells from other ranks {} (the \
             others' right-hand side is computed while those are exchanged)",
            comm.size(),
            column(0),
            column(1)
        )
        .map_err(EvolveError::Report)?;
    }
    let max_steps = u64::try_from(config.max_steps).unwrap_or(u64::MAX);
    let stop_time = if config.stop_time < 0.0 {
        f64::INFINITY
    } else {
        config.stop_time
    };
    let mut written = Vec::new();
    let mut last_plot = None;
    let mut last_check = (*start == Start::Resume).then(|| evolution.steps());
    let due = |interval: i64, step: u64| interval > 0 && step.is_multiple_of(interval as u64);

    let remaining = {
        let by_steps = max_steps.saturating_sub(evolution.steps());
        let by_time = ((stop_time - evolution.time()) / evolution.dt())
            .ceil()
            .max(0.0);
        by_steps.min(if by_time.is_finite() {
            by_time as u64
        } else {
            u64::MAX
        })
    };
    let bar = if progress && comm.is_root() {
        ProgressBar::with_draw_target(Some(remaining), ProgressDrawTarget::stderr())
    } else {
        ProgressBar::hidden()
    };
    bar.set_style(
        ProgressStyle::with_template("[{bar:30}] {pos}/{len} steps {msg} ({per_sec}, eta {eta})")
            .map_err(|e| EvolveError::Start(format!("progress bar: {e}")))?
            .progress_chars("=> "),
    );

    let output = |evolution: &Evolution,
                  norms: &mut Vec<Norms>,
                  written: &mut Vec<PathBuf>,
                  plot: bool,
                  check: bool|
     -> Result<(), EvolveError> {
        let step = evolution.steps();
        let need_norms = norms_every > 0 && step.is_multiple_of(norms_every) || plot;
        if !(need_norms || plot || check) {
            return Ok(());
        }
        let (h, n) = with_constraints(evolution, comm)?;
        if norms.last().is_none_or(|l| l.step < step) {
            norms.push(n);
        }
        if plot {
            let p = numbered(out_dir, &config.plot_prefix, step);
            plotfile::write_distributed(&p, &h, comm).map_err(|e| EvolveError::Write {
                path: p.clone(),
                source: e,
            })?;
            written.push(p);
        }
        if check {
            let p = numbered(out_dir, &config.check_prefix, step);
            let state = h.select(&CCZ4_VARS, "a checkpoint")?;
            plotfile::write_distributed(&p, &state, comm).map_err(|e| EvolveError::Write {
                path: p.clone(),
                source: e,
            })?;
            written.push(p);
            if comm.is_root() {
                write_norms(&norms_path, norms).map_err(|e| EvolveError::Write {
                    path: norms_path.clone(),
                    source: e,
                })?;
            }
        }
        Ok(())
    };

    let mut step_seconds = 0.0;
    let first_step = evolution.steps();
    // The initial state (not on resume: the checkpoint is that state).
    if *start != Start::Resume {
        let plot = due(config.plot_interval, evolution.steps());
        let check = due(config.checkpoint_interval, evolution.steps());
        output(&evolution, &mut norms, &mut written, plot, check)?;
        if plot {
            last_plot = Some(evolution.steps());
        }
        if check {
            last_check = Some(evolution.steps());
        }
    }
    while evolution.steps() < max_steps && evolution.time() < stop_time {
        let t = Instant::now();
        if let Err(e) = evolution.step() {
            bar.abandon();
            let kept = newest_checkpoint(out_dir, &config.check_prefix);
            if comm.is_root() {
                write_norms(&norms_path, &norms).ok();
            }
            return Err(EvolveError::Step {
                source: e,
                checkpoint: kept,
            });
        }
        step_seconds += t.elapsed().as_secs_f64();
        let step = evolution.steps();
        let plot = due(config.plot_interval, step);
        let check = due(config.checkpoint_interval, step);
        output(&evolution, &mut norms, &mut written, plot, check)?;
        if plot {
            last_plot = Some(step);
        }
        if check {
            last_check = Some(step);
        }
        if let Some(n) = norms.last() {
            bar.set_message(format!(
                "t = {:.4}, max |H| = {:.3e}",
                evolution.time(),
                n.values[0][1]
            ));
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    // The final plotfile and checkpoint, as GRTeclyn writes them.
    let step = evolution.steps();
    let plot = config.plot_interval >= 0 && last_plot != Some(step);
    let check = config.checkpoint_interval >= 0 && last_check != Some(step);
    output(&evolution, &mut norms, &mut written, plot, check)?;
    let png = out_dir.join(NORMS_PNG);
    if comm.is_root() {
        write_norms(&norms_path, &norms).map_err(|e| EvolveError::Write {
            path: norms_path.clone(),
            source: e,
        })?;
        plot_norms(&png, &norms)?;
    }
    written.push(norms_path);
    if png.is_file() {
        written.push(png);
    }
    Ok(Summary {
        steps: evolution.steps() - first_step,
        time: evolution.time(),
        step_seconds,
        cells: config.grid.n_cells(),
        last: norms.last().copied(),
        written,
    })
}

/// The evolution of `setup` from a GRTL box file (`.dat`) of its own boxes, at t = 0, step 0:
/// the grid's boxes in its order (x slowest), each of `box_cells + 2·ghost` points per edge
/// with the 25 CCZ4 variables in GRTeclyn's order (the ghost values are read and refilled).
/// A `.dat` has no geometry: its points are taken as the grid's cells.
///
/// # Errors
/// [`GrError::Shape`] naming the file, the grid and the boxes it needs if the file holds
/// another number or size of boxes; those of [`grtl::read_with_vars`] and
/// [`Evolution::new`].
pub fn state_from_dat(path: &Path, setup: gr_core::evolve::Setup) -> Result<Evolution, GrError> {
    let grid = setup.grid;
    let ghost = setup.rhs.kernel().info().ghost();
    let n = grid.box_cells + 2 * ghost;
    let bytes = std::fs::metadata(path)
        .map_err(|e| GrError::Io {
            path: path.to_path_buf(),
            source: e,
        })?
        .len();
    let per_box = (n * n * n * CCZ4_VARS.len() * 8) as u64;
    if bytes != per_box * grid.n_boxes() as u64 {
        return Err(GrError::Shape {
            what: format!(
                "GRTL box file {} as the state of a grid of {:?} cells in boxes of {}³ with {ghost} ghost cells",
                path.display(),
                grid.cells,
                grid.box_cells
            ),
            expected: format!(
                "{} boxes of {n}³ points × {} variables ({} bytes)",
                grid.n_boxes(),
                CCZ4_VARS.len(),
                per_box * grid.n_boxes() as u64
            ),
            got: format!("{bytes} bytes"),
        });
    }
    let boxes = grtl::read_with_vars(path, n, &CCZ4_VARS)?;
    Evolution::new(setup, boxes, 0.0, 0)
}
