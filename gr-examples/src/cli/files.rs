//! The file formats the commands read and write: GRTL box files (`.dat`), AMReX plotfiles
//! (a folder with a `Header`) and Chombo HDF5 files (`.h5`, `.hdf5`; the `hdf5` feature).

use std::path::{Path, PathBuf};

use clap::ValueEnum;
use gr_core::tiles::Fill;
use gr_core::{plotfile, GrError, Hierarchy, IndexBox, LevelOptions};

use super::{CliError, Result};

/// The format of a state file (`--format`; by default from the path).
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Format {
    /// A GRTL box file: raw float64 boxes, no header (needs --dx and --box-size).
    Dat,
    /// An AMReX plotfile folder (GRTeclyn's output): `Header`, `Level_N/`.
    Plotfile,
    /// A Chombo HDF5 file (GRChombo's output, AMReX's HDF5 plotfiles).
    Hdf5,
}

impl Format {
    /// The format of `path`: a folder (or a path whose parent has no such file but that ends
    /// in neither `.dat` nor `.h5`/`.hdf5`) is a plotfile, `.h5`/`.hdf5` is HDF5, anything
    /// else a GRTL box file.
    #[must_use]
    pub fn of_path(path: &Path) -> Format {
        match path.extension().and_then(|e| e.to_str()) {
            Some("h5" | "hdf5") => Format::Hdf5,
            Some("dat") => Format::Dat,
            _ if path.is_dir() || path.extension().is_none() => Format::Plotfile,
            _ => Format::Dat,
        }
    }

    /// The format `explicit` or, without it, that of the path.
    #[must_use]
    pub fn resolve(explicit: Option<Format>, path: &Path) -> Format {
        explicit.unwrap_or_else(|| Format::of_path(path))
    }
}

/// Parses `NAME=OURNAME` of `--var`.
///
/// # Errors
/// A message if there is no `=` or a side is empty.
pub fn parse_rename(s: &str) -> std::result::Result<(String, String), String> {
    match s.split_once('=') {
        Some((a, b)) if !a.trim().is_empty() && !b.trim().is_empty() => {
            Ok((a.trim().to_string(), b.trim().to_string()))
        }
        _ => Err(format!(
            "`{s}` is not NAME=OURNAME (the file's variable name, then ours, e.g. alpha=lapse)"
        )),
    }
}

/// Reads a plotfile or an HDF5 file and renames its variables (`renames`: file name, our
/// name).
///
/// # Errors
/// [`CliError::Read`] with the reader's error (it names the file, level, box and
/// variable), or for a rename of a variable the file does not have.
pub fn read_hierarchy(
    path: &Path,
    format: Format,
    renames: &[(String, String)],
) -> Result<Hierarchy> {
    let err = |source| CliError::Read {
        path: path.into(),
        source,
    };
    let mut h = read_levels_file(path, format).map_err(err)?;
    for (from, to) in renames {
        let i = h.var_index(from).ok_or_else(|| {
            err(GrError::InvalidParameter {
                name: format!("--var {from}={to}"),
                why: format!(
                    "the file has no variable '{from}' (it has: {})",
                    h.vars.join(", ")
                ),
            })
        })?;
        h.vars[i].clone_from(to);
    }
    h.check().map_err(err)?;
    Ok(h)
}

/// Reads a plotfile or an HDF5 file as it is (every level, the file's variable names).
///
/// # Errors
/// The reader's error (it names the file, level, box and variable), or
/// [`GrError::InvalidParameter`] for [`Format::Dat`] (a box file has no levels) and for HDF5
/// without the `hdf5` feature.
pub fn read_levels_file(path: &Path, format: Format) -> gr_core::Result<Hierarchy> {
    match format {
        Format::Plotfile => plotfile::read(path),
        Format::Hdf5 => read_hdf5(path),
        Format::Dat => Err(GrError::InvalidParameter {
            name: "format".into(),
            why: "a GRTL box file has no levels".into(),
        }),
    }
}

/// Level 0 of a plotfile or HDF5 file, of the patches that meet the index boxes `cover`
/// only (the other patches' values are not read; an HDF5 file's finer levels have none).
///
/// # Errors
/// As [`read_levels_file`].
pub fn read_level0_covering(
    path: &Path,
    format: Format,
    cover: &[IndexBox],
) -> gr_core::Result<Hierarchy> {
    match format {
        Format::Plotfile => plotfile::read_levels_covering(path, &[0], cover),
        Format::Hdf5 => read_hdf5_covering(path, cover),
        Format::Dat => read_levels_file(path, format),
    }
}

#[cfg(feature = "hdf5")]
fn read_hdf5(path: &Path) -> gr_core::Result<Hierarchy> {
    gr_core::chombo::read(path).map(|(h, _)| h)
}

#[cfg(feature = "hdf5")]
fn read_hdf5_covering(path: &Path, cover: &[IndexBox]) -> gr_core::Result<Hierarchy> {
    gr_core::chombo::read_covering(path, 0, cover).map(|(h, _)| h)
}

#[cfg(not(feature = "hdf5"))]
fn read_hdf5(_: &Path) -> gr_core::Result<Hierarchy> {
    Err(no_hdf5())
}

#[cfg(not(feature = "hdf5"))]
fn read_hdf5_covering(_: &Path, _: &[IndexBox]) -> gr_core::Result<Hierarchy> {
    Err(no_hdf5())
}

#[cfg(not(feature = "hdf5"))]
fn no_hdf5() -> GrError {
    GrError::InvalidParameter {
        name: "HDF5 file".into(),
        why: "this gr was built without the `hdf5` feature (rebuild with it, and the \
              system's libhdf5: apt-get install libhdf5-dev pkg-config)"
            .into(),
    }
}

impl Format {
    /// The format levels are written in to `path`: HDF5 for `.h5`/`.hdf5`, else a plotfile.
    #[must_use]
    pub fn of_levels_output(path: &Path) -> Format {
        match Format::of_path(path) {
            Format::Hdf5 => Format::Hdf5,
            _ => Format::Plotfile,
        }
    }
}

/// The grid spacing of the GRTL box file `input`: `--dx`, which such a file needs.
///
/// # Errors
/// [`CliError::Usage`] if `--dx` is missing.
pub fn box_file_dx(input: &Path, dx: Option<f64>) -> Result<f64> {
    dx.ok_or_else(|| {
        CliError::Usage(format!(
            "{} is a GRTL box file, which stores no grid spacing: give it with --dx DX",
            input.display()
        ))
    })
}

/// Reads the plotfile or HDF5 file `input` (`format`) with the names `renames`, and the levels
/// `asked` selects ([`select_levels`]).
///
/// # Errors
/// [`CliError::Read`] naming the file (and level, box, variable where the reader knows them),
/// or for `--dx` (`dx` given), which such a file gives per level.
pub fn read_levels(
    input: &Path,
    format: Format,
    dx: Option<f64>,
    renames: &[(String, String)],
    asked: &[usize],
) -> Result<(Hierarchy, Vec<usize>)> {
    if dx.is_some() {
        return Err(CliError::Read {
            path: input.into(),
            source: GrError::InvalidParameter {
                name: "--dx".into(),
                why: "plotfiles and HDF5 files give the grid spacing of each level".into(),
            },
        });
    }
    let h = read_hierarchy(input, format, renames)?;
    let levels = select_levels(input, &h, asked)?;
    Ok((h, levels))
}

/// How levels are cut into boxes of `box_size` points per edge (ghost points included) for a
/// kernel of `ghost` ghost points, filled from the coarser level if `from_coarse`.
#[must_use]
pub fn level_options(box_size: usize, ghost: usize, from_coarse: bool) -> LevelOptions {
    LevelOptions {
        box_interior: box_size.saturating_sub(2 * ghost).max(1),
        fill: if from_coarse {
            Fill::Coarse
        } else {
            Fill::Flat
        },
    }
}

/// Writes `h` as a plotfile folder or, for `format` [`Format::Hdf5`], a Chombo HDF5 file.
///
/// # Errors
/// [`CliError::Write`] with the writer's error.
pub fn write_hierarchy(path: &Path, format: Format, h: &Hierarchy) -> Result<()> {
    let err = |source| CliError::Write {
        path: path.into(),
        source,
    };
    match format {
        Format::Plotfile => plotfile::write(path, h).map_err(err),
        Format::Hdf5 => write_hdf5(path, h).map_err(err),
        Format::Dat => Err(err(GrError::InvalidParameter {
            name: "format".into(),
            why: "levels are written as a plotfile or an HDF5 file".into(),
        })),
    }
}

#[cfg(feature = "hdf5")]
fn write_hdf5(path: &Path, h: &Hierarchy) -> gr_core::Result<()> {
    gr_core::chombo::write(path, h, &gr_core::chombo::Meta::new(h))
}

#[cfg(not(feature = "hdf5"))]
fn write_hdf5(_: &Path, _: &Hierarchy) -> gr_core::Result<()> {
    Err(no_hdf5())
}

/// The levels `--level` selects (all of `h`'s when empty), sorted and checked.
///
/// # Errors
/// [`CliError::Read`] naming a level the file does not have.
pub fn select_levels(path: &Path, h: &Hierarchy, asked: &[usize]) -> Result<Vec<usize>> {
    let mut levels: Vec<usize> = if asked.is_empty() {
        (0..h.levels.len()).collect()
    } else {
        asked.to_vec()
    };
    levels.sort_unstable();
    levels.dedup();
    if let Some(&l) = levels.iter().find(|&&l| l >= h.levels.len()) {
        return Err(CliError::Read {
            path: PathBuf::from(path),
            source: GrError::InvalidParameter {
                name: format!("--level {l}"),
                why: format!(
                    "the file has levels 0 to {}",
                    h.levels.len().saturating_sub(1)
                ),
            },
        });
    }
    Ok(levels)
}
