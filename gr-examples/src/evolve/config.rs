//! The settings of `gr evolve` from a GRTeclyn parameter file (AMReX ParmParse syntax, or the
//! same keys as TOML): the keys of GRTeclyn's `Examples/BinaryBH/params*.txt`, read with
//! GRTeclyn's defaults (`AMReXParameters.hpp`, `SimulationParametersBase.hpp`, the
//! example's `SimulationParameters.hpp`).
//!
//! Keys that would change the evolution but that `gr` does not implement (`max_level > 0`,
//! 6th-order derivatives, extrapolating or mixed boundaries, `restart_file`) are errors naming
//! the key; keys of diagnostics `gr` does not compute (Weyl₄ extraction, puncture tracking, the
//! regridding settings of a one-level run, ...) and unknown keys are warnings.

use std::path::PathBuf;

use gr_core::ccz4_rhs::{rhs_kernel, Formulation};
use gr_core::evolve::{Boundaries, Boundary, Fixes, Setup, UniformGrid};
use gr_core::initial_data::{BoostedPuncture, BowenYorkBinary};
use gr_core::parmparse::ParmParse;
use gr_core::{GrError, Result};

/// The keys GRTeclyn reads that do not change a one-level evolution by `gr` (diagnostics and
/// the settings of mesh refinement, output verbosity): read, and reported as ignored.
const IGNORED: &[&str] = &[
    "verbosity",
    "amr.derive_plot_vars",
    "amr.v",
    "activate_extraction",
    "extraction_center",
    "extraction_level",
    "extraction_levels",
    "extraction_radius",
    "extraction_radii",
    "num_extraction_radii",
    "num_points_phi",
    "num_points_theta",
    "num_modes",
    "modes",
    "write_extraction",
    "extraction_subpath",
    "extraction_file_prefix",
    "integral_file_prefix",
    "track_punctures",
    "puncture_tracking_level",
    "calculate_constraint_norms",
    "regrid_interval",
    "regrid_threshold",
    "regrid_thresholds",
    "tag_buffer_size",
    "grid_buffer_size",
    "fill_ratio",
    "print_progress_only_to_rank_0",
    "pout_prefix",
    "pout_subpath",
    "data_subpath",
    "nan_check",
];

/// Everything `gr evolve` needs from a parameter file.
#[derive(Clone, Debug)]
pub struct EvolveConfig {
    /// The parameter file.
    pub path: PathBuf,
    /// The grid (`N_full`/`N`, `L_full`/`L`, `max_grid_size`; halved along reflective axes).
    pub grid: UniformGrid,
    /// The boundary conditions (`isPeriodic`, `lo_boundary`, `hi_boundary`, `center`,
    /// `nonzero_asymptotic_vars`/`_values`).
    pub boundaries: Boundaries,
    /// `min_chi`, `min_lapse` (trace removal always, as GRTeclyn).
    pub fixes: Fixes,
    /// `formulation` (0 CCZ4, 1 BSSN).
    pub formulation: Formulation,
    /// The right-hand side's parameters (name as the kernel has it, value).
    pub params: Vec<(String, f64)>,
    /// `dt_multiplier`.
    pub dt_multiplier: f64,
    /// `stop_time` (a negative value: no limit).
    pub stop_time: f64,
    /// `max_steps` (a negative value: no limit).
    pub max_steps: i64,
    /// `amr.plot_int`, else `plot_interval` (0: no periodic plotfiles; negative: none at all).
    pub plot_interval: i64,
    /// `amr.check_int`, else `checkpoint_interval` (as `plot_interval`).
    pub checkpoint_interval: i64,
    /// `output_path` (where the plotfiles, checkpoints and norms go).
    pub output_path: PathBuf,
    /// `amr.plot_file` (default `plt`).
    pub plot_prefix: String,
    /// `amr.check_file` (default `chk`).
    pub check_prefix: String,
    /// The binary of `massA`, `massB`, `centerA`/`offsetA`, ..., `momentumA`, `momentumB`
    /// (one puncture without `massB`; `None` when the file has no `massA` and the state comes
    /// from elsewhere).
    pub binary: Option<BowenYorkBinary>,
    /// What the file asks for that `gr` ignores, and unknown keys, one line each.
    pub warnings: Vec<String>,
}

/// The error of key `key` of `pp`: the file and line, the key and why.
fn bad(pp: &ParmParse, key: &str, why: impl Into<String>) -> GrError {
    GrError::Parameter {
        path: pp.file(key).unwrap_or(pp.path()).to_path_buf(),
        line: pp.line(key).unwrap_or(0),
        key: Some(key.into()),
        why: why.into(),
    }
}

/// A number with a default.
fn f64_or(pp: &ParmParse, key: &str, default: f64) -> Result<f64> {
    Ok(pp.f64(key)?.unwrap_or(default))
}

/// Three numbers with a default.
fn vec3_or(pp: &ParmParse, key: &str, default: [f64; 3]) -> Result<[f64; 3]> {
    Ok(pp.f64s(key, 3)?.map_or(default, |v| [v[0], v[1], v[2]]))
}

/// Three integers with a default.
fn ints3_or(pp: &ParmParse, key: &str, default: [i64; 3]) -> Result<[i64; 3]> {
    Ok(pp.ints(key, 3)?.map_or(default, |v| [v[0], v[1], v[2]]))
}

/// The first of `keys` that the file has, as an integer, or `default`.
fn first_int(pp: &ParmParse, keys: &[&str], default: i64) -> Result<i64> {
    for k in keys {
        if let Some(v) = pp.int(k)? {
            return Ok(v);
        }
    }
    Ok(default)
}

impl EvolveConfig {
    /// The evolution's setup: the grid, boundaries and fixes, and the right-hand-side kernel
    /// of `formulation` with `params`.
    ///
    /// # Errors
    /// [`GrError::InvalidParameter`] for a parameter the kernel does not have.
    pub fn setup(&self) -> Result<Setup> {
        let mut rhs = rhs_kernel(self.formulation).call();
        for (name, value) in &self.params {
            rhs = rhs.param(name, *value)?;
        }
        Ok(Setup {
            grid: self.grid,
            boundaries: self.boundaries.clone(),
            fixes: self.fixes,
            rhs,
            dt_multiplier: self.dt_multiplier,
        })
    }

    /// Reads the settings from a parsed parameter file. `need_binary`: the initial data come
    /// from the file's `massA`, ... (an error if they are missing).
    ///
    /// # Errors
    /// [`GrError::Parameter`] naming the file, line and key of a missing, malformed,
    /// out-of-range or unsupported setting.
    pub fn from_params(pp: &ParmParse, need_binary: bool) -> Result<Self> {
        let mut warnings = Vec::new();
        // What gr does not implement.
        if let Some(l) = pp.int("max_level")? {
            if l != 0 {
                return Err(bad(pp, "max_level", format!(
                    "{l}: gr evolve runs one level (max_level = 0); mesh refinement is not implemented"
                )));
            }
        }
        if let Some(o) = pp.int("max_spatial_derivative_order")? {
            if o != 4 {
                return Err(bad(
                    pp,
                    "max_spatial_derivative_order",
                    format!("{o}: only 4th-order derivatives are implemented"),
                ));
            }
        }
        if let Some(g) = pp.int("num_ghosts")? {
            if g < 3 {
                return Err(bad(
                    pp,
                    "num_ghosts",
                    format!("{g}: must be >= 3 (GRTeclyn's check)"),
                ));
            }
        }
        if pp.contains("restart_file") {
            return Err(bad(pp, "restart_file",
                "gr does not read AMReX checkpoints; start from a plotfile with --from, or resume a gr run with --resume"));
        }
        let boundaries_and_n = read_boundaries_and_grid(pp)?;
        let (boundaries, grid) = boundaries_and_n;
        let formulation = match pp.int("formulation")?.unwrap_or(0) {
            0 => Formulation::Ccz4,
            1 => Formulation::Bssn,
            f => {
                return Err(bad(
                    pp,
                    "formulation",
                    format!("{f}: must be 0 (CCZ4) or 1 (BSSN)"),
                ))
            }
        };
        let mut params = Vec::new();
        for (key, default) in [
            ("lapse_advec_coeff", 1.0),
            ("lapse_coeff", 2.0),
            ("lapse_power", 1.0),
            ("shift_advec_coeff", 0.0),
            ("shift_Gamma_coeff", 0.75),
            ("eta", 1.0),
            ("kappa1", 0.1),
            ("kappa2", 0.0),
            ("kappa3", 1.0),
            ("sigma", 0.1),
        ] {
            params.push((key.to_string(), f64_or(pp, key, default)?));
        }
        let covariant = pp.bool("covariantZ4")?.unwrap_or(true);
        params.push(("covariantZ4".into(), if covariant { 1.0 } else { 0.0 }));
        let dt_multiplier = f64_or(pp, "dt_multiplier", 0.25)?;
        if !(dt_multiplier > 0.0 && dt_multiplier < 1.0) {
            return Err(bad(
                pp,
                "dt_multiplier",
                format!("{dt_multiplier}: must be > 0 and < 1 for stability"),
            ));
        }
        if dt_multiplier > 0.5 {
            warnings.push(format!(
                "dt_multiplier = {dt_multiplier} is unlikely to be stable for > 0.5"
            ));
        }
        let sigma = params
            .iter()
            .find(|(k, _)| k == "sigma")
            .map_or(0.1, |p| p.1);
        if !(0.0..=2.0 / dt_multiplier).contains(&sigma) {
            return Err(bad(
                pp,
                "sigma",
                format!(
                    "{sigma}: must be >= 0 and <= 2 / dt_multiplier = {} for stability",
                    2.0 / dt_multiplier
                ),
            ));
        }
        let fixes = Fixes {
            min_chi: Some(f64_or(pp, "min_chi", 1e-4)?),
            min_lapse: Some(f64_or(pp, "min_lapse", 1e-4)?),
            ..Fixes::default()
        };
        let stop_time = f64_or(pp, "stop_time", 1.0)?;
        let max_steps = pp.int("max_steps")?.unwrap_or(1_000_000);
        let plot_interval = first_int(pp, &["amr.plot_int", "plot_interval"], 0)?;
        let checkpoint_interval = first_int(pp, &["amr.check_int", "checkpoint_interval"], 1)?;
        let output_path = PathBuf::from(pp.string("output_path")?.unwrap_or_default());
        let plot_prefix = pp.string("amr.plot_file")?.unwrap_or_else(|| "plt".into());
        let check_prefix = pp.string("amr.check_file")?.unwrap_or_else(|| "chk".into());
        let binary = if pp.contains("massA") || need_binary {
            Some(read_binary(pp, boundaries.center)?)
        } else {
            None
        };
        // Keys read above under another spelling, and the box settings GRTeclyn checks but
        // that do not change a run cut into equal boxes: known, not warned about.
        for key in [
            "plot_interval",
            "checkpoint_interval",
            "block_factor",
            "min_box_size",
            "max_box_size",
        ] {
            let _ = pp.contains(key);
        }
        for key in IGNORED {
            if pp.contains(key) {
                warnings.push(format!(
                    "{key}: ignored (gr evolve does not implement this diagnostic or setting)"
                ));
            }
        }
        for key in pp.unused() {
            warnings.push(format!("{key}: unknown key, ignored"));
        }
        Ok(EvolveConfig {
            path: pp.path().to_path_buf(),
            grid,
            boundaries,
            fixes,
            formulation,
            params,
            dt_multiplier,
            stop_time,
            max_steps,
            plot_interval,
            checkpoint_interval,
            output_path,
            plot_prefix,
            check_prefix,
            binary,
            warnings,
        })
    }
}

/// The boundaries and the grid (they depend on each other: reflective axes halve the cells,
/// the default centre depends on both).
fn read_boundaries_and_grid(pp: &ParmParse) -> Result<(Boundaries, UniformGrid)> {
    let periodic = ints3_or(pp, "isPeriodic", [1, 1, 1])?;
    let face = |key: &str, codes: [i64; 3]| -> Result<[Boundary; 3]> {
        let mut out = [Boundary::Static; 3];
        for d in 0..3 {
            out[d] = if periodic[d] != 0 {
                Boundary::Periodic
            } else {
                Boundary::from_code(codes[d]).ok_or_else(|| {
                    bad(pp, key, format!(
                        "code {} on axis {d}: gr implements 0 (static), 1 (Sommerfeld) and 2 (reflective); 3 (extrapolating) and 4 (mixed) are not implemented",
                        codes[d]
                    ))
                })?
            };
        }
        Ok(out)
    };
    let lo = face("lo_boundary", ints3_or(pp, "lo_boundary", [0; 3])?)?;
    let hi = face("hi_boundary", ints3_or(pp, "hi_boundary", [0; 3])?)?;
    let reflective = |d: usize| lo[d] == Boundary::Reflective || hi[d] == Boundary::Reflective;

    // N_full / N, or N1..N3 (each _full or not): GRTeclyn's read_grid_params.
    let n_all_full = pp.int("N_full")?;
    let n_all = pp.int("N")?;
    if n_all_full.is_some() && n_all.is_some() {
        return Err(bad(pp, "N", "give N or N_full, not both"));
    }
    let mut cells = [0usize; 3];
    let mut cells_full = [0usize; 3];
    for d in 0..3 {
        let name = format!("N{}", d + 1);
        let name_full = format!("{name}_full");
        let (value, full, key) = if let Some(v) = n_all_full {
            (v, true, "N_full".to_string())
        } else if let Some(v) = n_all {
            (v, false, "N".to_string())
        } else if let Some(v) = pp.int(&name_full)? {
            (v, true, name_full)
        } else if let Some(v) = pp.int(&name)? {
            (v, false, name)
        } else {
            return Err(bad(
                pp,
                "N_full",
                "give N_full or N (or N1..N3, each with or without _full)",
            ));
        };
        if value <= 0 {
            return Err(bad(pp, &key, format!("{value}: must be > 0")));
        }
        let value = value as usize;
        if full {
            if reflective(d) {
                if !value.is_multiple_of(2) {
                    return Err(bad(
                        pp,
                        &key,
                        format!(
                            "{value}: must be a multiple of 2 along axis {d}, which is reflective"
                        ),
                    ));
                }
                cells[d] = value / 2;
            } else {
                cells[d] = value;
            }
            cells_full[d] = value;
        } else {
            cells[d] = value;
            cells_full[d] = if reflective(d) { 2 * value } else { value };
        }
    }
    let max_n = *cells.iter().max().unwrap_or(&1) as f64;
    let max_n_full = *cells_full.iter().max().unwrap_or(&1) as f64;
    let l = match (pp.f64("L_full")?, pp.f64("L")?) {
        (Some(_), Some(_)) => return Err(bad(pp, "L", "give L or L_full, not both")),
        (Some(lf), None) => lf * max_n / max_n_full,
        (None, l) => l.unwrap_or(1.0),
    };
    if !(l.is_finite() && l > 0.0) {
        return Err(bad(
            pp,
            if pp.contains("L") { "L" } else { "L_full" },
            format!("{l}: must be > 0"),
        ));
    }
    let dx = l / max_n;
    let max_grid = first_int(pp, &["max_grid_size", "max_box_size"], 64)?;
    if max_grid <= 0 {
        return Err(bad(pp, "max_grid_size", format!("{max_grid}: must be > 0")));
    }
    let box_cells = UniformGrid::largest_box(cells, max_grid as usize);
    if box_cells < 3 {
        return Err(bad(pp, "max_grid_size", format!(
            "the domain of {cells:?} cells has no common box edge of 3 cells or more up to {max_grid}: gr cuts the grid into equal cubic boxes"
        )));
    }
    let grid = UniformGrid::new(cells, dx, [0.0; 3], box_cells)?;
    let mut default_center: [f64; 3] = std::array::from_fn(|d| 0.5 * cells[d] as f64 * dx);
    for d in 0..3 {
        if lo[d] == Boundary::Reflective && hi[d] != Boundary::Reflective {
            default_center[d] = 0.0;
        } else if hi[d] == Boundary::Reflective && lo[d] != Boundary::Reflective {
            default_center[d] = dx * cells[d] as f64;
        }
    }
    let center = vec3_or(pp, "center", default_center)?;
    let mut asymptotic = Vec::new();
    if lo.iter().chain(&hi).any(|b| *b == Boundary::Sommerfeld) {
        if let Some(vars) = pp.strings("nonzero_asymptotic_vars")? {
            let values = pp
                .f64s("nonzero_asymptotic_values", vars.len())?
                .ok_or_else(|| {
                    bad(
                        pp,
                        "nonzero_asymptotic_vars",
                        "needs nonzero_asymptotic_values, one per variable",
                    )
                })?;
            for v in &vars {
                if !gr_core::CCZ4_VARS.contains(&v.as_str()) {
                    return Err(bad(
                        pp,
                        "nonzero_asymptotic_vars",
                        format!(
                            "`{v}` is not a CCZ4 variable ({})",
                            gr_core::CCZ4_VARS.join(" ")
                        ),
                    ));
                }
            }
            asymptotic = vars.into_iter().zip(values).collect();
        }
    }
    let boundaries = Boundaries {
        lo,
        hi,
        center,
        asymptotic,
    };
    boundaries.check()?;
    Ok((boundaries, grid))
}

/// `BinaryBH`'s two punctures: `massA`, `momentumA`, `centerA` (default `center`) plus
/// `offsetA` (default 0), and the same for B; without `massB`, puncture A alone (a single
/// boosted black hole).
fn read_binary(pp: &ParmParse, center: [f64; 3]) -> Result<BowenYorkBinary> {
    let mut punctures = Vec::new();
    for bh in ["A", "B"] {
        let mass_key = format!("mass{bh}");
        if bh == "B" && !pp.contains(&mass_key) {
            break;
        }
        let mass = pp
            .f64(&mass_key)?
            .ok_or_else(|| bad(pp, &mass_key, "missing: the initial data (BinaryBH) need the masses massA and massB, or start from a file with --from"))?;
        if !(mass.is_finite() && mass > 0.0) {
            return Err(bad(pp, &mass_key, format!("{mass}: must be > 0")));
        }
        let momentum = vec3_or(pp, &format!("momentum{bh}"), [0.0; 3])?;
        let c = vec3_or(pp, &format!("center{bh}"), center)?;
        let o = vec3_or(pp, &format!("offset{bh}"), [0.0; 3])?;
        punctures.push(BoostedPuncture {
            mass,
            center: std::array::from_fn(|d| c[d] + o[d]),
            momentum,
        });
    }
    BowenYorkBinary::new(punctures)
}
