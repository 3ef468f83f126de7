//! `gr convert IN OUT`: between GRTL box files, AMReX plotfiles and Chombo HDF5 files.
//!
//! A GRTL box file holds boxes without positions; as a plotfile or HDF5 file its boxes become
//! the patches of one level, box `b` at cell indices `b·N ..= b·N + N − 1` along x (so that
//! they do not overlap), with spacing `--dx`. Back to `.dat`, every patch of the chosen
//! levels must be a cube of one size `N`; they are written in file order.

use std::io::Write;
use std::path::PathBuf;

use clap::Args;
use gr_core::amr::{Centering, Hierarchy, IndexBox, Level, Patch};
use gr_core::{grtl, Boxes, GrError};
use ndarray::{s, Array5, Axis};

use super::files::{parse_rename, read_hierarchy, select_levels, write_hierarchy, Format};
use super::{CliError, Result};

/// The arguments of `gr convert`.
#[derive(Clone, Debug, Args)]
pub struct ConvertArgs {
    /// The file to read: .dat, a plotfile folder, or .h5/.hdf5.
    #[arg(value_name = "IN")]
    pub input: PathBuf,
    /// The file to write (its format from the path as IN's, or --to).
    #[arg(value_name = "OUT")]
    pub output: PathBuf,
    /// IN's format [default: from the path].
    #[arg(long, value_enum)]
    pub from: Option<Format>,
    /// OUT's format [default: from the path].
    #[arg(long, value_enum)]
    pub to: Option<Format>,
    /// The variables of a .dat input, comma separated, in file order [default: the 25 CCZ4
    /// variables].
    #[arg(long, value_delimiter = ',', value_name = "NAMES")]
    pub vars: Vec<String>,
    /// Points per box edge of a .dat input.
    #[arg(long, value_name = "N", default_value_t = 16)]
    pub box_size: usize,
    /// Grid spacing of a .dat input.
    #[arg(long, value_name = "DX", value_parser = super::positive_f64)]
    pub dx: Option<f64>,
    /// A level of a plotfile or HDF5 input (repeatable) [default: every level].
    #[arg(long = "level", value_name = "L")]
    pub levels: Vec<usize>,
    /// A variable of the input under another name, NAME=OURNAME (repeatable).
    #[arg(long = "var", value_name = "NAME=OURNAME", value_parser = parse_rename)]
    pub renames: Vec<(String, String)>,
}

/// The boxes of a GRTL file as one level of patches side by side along x.
fn boxes_to_hierarchy(boxes: &Boxes, dx: f64) -> Hierarchy {
    let n = boxes.n() as i64;
    let nb = boxes.n_boxes() as i64;
    let patches = boxes
        .data
        .axis_iter(Axis(0))
        .enumerate()
        .map(|(b, d)| Patch {
            bx: IndexBox {
                lo: [b as i64 * n, 0, 0],
                hi: [b as i64 * n + n - 1, n - 1, n - 1],
            },
            data: d.to_owned(),
        })
        .collect();
    let extent = [(nb * n) as f64 * dx, n as f64 * dx, n as f64 * dx];
    Hierarchy {
        vars: boxes.vars.clone(),
        time: 0.0,
        prob_lo: [0.0; 3],
        prob_hi: extent,
        centering: Centering::Cell,
        ref_ratios: Vec::new(),
        levels: vec![Level {
            dx,
            domain: IndexBox {
                lo: [0; 3],
                hi: [nb * n - 1, n - 1, n - 1],
            },
            step: 0,
            patches,
        }],
    }
}

/// The patches of `levels` as boxes: each must be a cube of the first one's size.
fn hierarchy_to_boxes(h: &Hierarchy, levels: &[usize]) -> gr_core::Result<Boxes> {
    let patches: Vec<(usize, usize, &Patch)> = levels
        .iter()
        .flat_map(|&l| {
            h.levels[l]
                .patches
                .iter()
                .enumerate()
                .map(move |(b, p)| (l, b, p))
        })
        .collect();
    let Some((_, _, first)) = patches.first() else {
        return Err(GrError::InvalidParameter {
            name: "levels".into(),
            why: "they have no patches".into(),
        });
    };
    let n = first.bx.shape()[0];
    let mut data = Array5::zeros((patches.len(), h.vars.len(), n, n, n));
    for (i, (l, b, p)) in patches.iter().enumerate() {
        if p.bx.shape() != [n; 3] {
            return Err(GrError::Shape {
                what: format!("level {l}, patch {b} {} as a GRTL box", p.bx),
                expected: format!("a cube of {n}^3 points (the first patch's size)"),
                got: format!("{:?}", p.bx.shape()),
            });
        }
        data.slice_mut(s![i, .., .., .., ..]).assign(&p.data);
    }
    Boxes::new(data, h.vars.clone())
}

/// Runs `gr convert`, writing one line to `out`.
///
/// # Errors
/// [`CliError::Read`] or [`CliError::Write`] with what is wrong.
pub fn run(args: &ConvertArgs, out: &mut dyn Write) -> Result<()> {
    let from = Format::resolve(args.from, &args.input);
    let to = args
        .to
        .unwrap_or_else(|| match Format::of_path(&args.output) {
            Format::Dat if args.output.extension().is_none() => Format::Plotfile,
            f => f,
        });
    let read_err = |source| CliError::Read {
        path: args.input.clone(),
        source,
    };
    let (h, levels) = if from == Format::Dat {
        let dx = args.dx.ok_or_else(|| {
            CliError::Usage(format!(
                "{} is a GRTL box file, which stores no grid spacing: give it with --dx DX",
                args.input.display()
            ))
        })?;
        let vars: Vec<&str> = if args.vars.is_empty() {
            gr_core::CCZ4_VARS.to_vec()
        } else {
            args.vars.iter().map(String::as_str).collect()
        };
        let boxes = grtl::read_with_vars(&args.input, args.box_size, &vars).map_err(read_err)?;
        (boxes_to_hierarchy(&boxes, dx), vec![0])
    } else {
        let h = read_hierarchy(&args.input, from, &args.renames)?;
        let levels = select_levels(&args.input, &h, &args.levels)?;
        (h, levels)
    };
    let write_err = |source| CliError::Write {
        path: args.output.clone(),
        source,
    };
    if to == Format::Dat {
        let boxes = hierarchy_to_boxes(&h, &levels).map_err(write_err)?;
        grtl::write(&args.output, &boxes).map_err(write_err)?;
        writeln!(
            out,
            "wrote {}: {} box(es) of {}^3 points, variables {}",
            args.output.display(),
            boxes.n_boxes(),
            boxes.n(),
            boxes.vars.join(",")
        )
        .map_err(CliError::Report)?;
        return Ok(());
    }
    let ratios = h.ratios_between(&levels).map_err(read_err)?;
    let selected = Hierarchy {
        vars: h.vars.clone(),
        ref_ratios: ratios,
        levels: levels.iter().map(|&l| h.levels[l].clone()).collect(),
        ..h.clone_geometry()
    };
    write_hierarchy(&args.output, to, &selected)?;
    writeln!(
        out,
        "wrote {} ({to:?}): {} level(s), {} variables",
        args.output.display(),
        selected.levels.len(),
        selected.vars.len()
    )
    .map_err(CliError::Report)?;
    Ok(())
}
