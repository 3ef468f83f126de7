//! `gr generate`: analytic initial data written as GRTL box files.

use std::io::Write;
use std::path::PathBuf;

use clap::{Args, Subcommand};
use gr_core::ccz4::{self, Ricci};
use gr_core::initial_data::{
    sample_boxes, BoxLayout, Excision, KerrSchild, MetricInitialData, SampledBoxes,
};
use gr_core::{grtl, Gauge, GrError};

use super::{CliError, Result};

/// What `gr generate` can generate.
#[derive(Clone, Debug, Subcommand)]
pub enum GenerateCommand {
    /// A Schwarzschild black hole in Kerr–Schild coordinates.
    ///
    /// Writes a row of --boxes boxes of --box-size^3 points along +x, tiled so that their
    /// interiors (all but the 2 ghost points on each face) abut. The first point of the first
    /// box is at distance 2M (the horizon) from the centre along +x, and the boxes are
    /// centred on the black hole in y and z, so no point is inside the horizon. The
    /// Kerr–Schild slice is regular at the horizon; the lapse and shift are those of the
    /// metric, Theta = B = 0.
    Schwarzschild(SchwarzschildArgs),
}

/// The arguments of `gr generate schwarzschild`.
#[derive(Clone, Debug, Args)]
pub struct SchwarzschildArgs {
    /// The GRTL box file to write (replaced atomically if it exists).
    #[arg(short, long, value_name = "OUT.dat")]
    pub output: PathBuf,
    /// Mass M of the black hole.
    #[arg(long, default_value_t = 1.0, value_parser = super::positive_f64)]
    pub mass: f64,
    /// Grid spacing.
    #[arg(long, default_value_t = 0.1, value_parser = super::positive_f64)]
    pub dx: f64,
    /// Points per box edge N, ghost points included.
    #[arg(long, value_name = "N", default_value_t = 16, value_parser = super::box_size)]
    pub box_size: usize,
    /// Number of boxes (a row along +x).
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u32).range(1..))]
    pub boxes: u32,
    /// Position of the black hole, as x,y,z.
    #[arg(long, value_name = "X,Y,Z", default_value = "0,0,0", value_parser = point3, allow_hyphen_values = true)]
    pub centre: [f64; 3],
}

impl SchwarzschildArgs {
    /// The default arguments (M = 1, dx = 0.1, N = 16, 2 boxes, centre at the origin) with
    /// the output file `output`.
    #[must_use]
    pub fn with_defaults(output: PathBuf) -> Self {
        SchwarzschildArgs {
            output,
            mass: 1.0,
            dx: 0.1,
            box_size: 16,
            boxes: 2,
            centre: [0.0; 3],
        }
    }

    /// The box layout: `boxes` boxes along +x with abutting interiors, point (0, 0, 0) of box
    /// 0 at `centre + (2M, −(N−1)dx/2, −(N−1)dx/2)`.
    ///
    /// # Errors
    /// [`GrError::InvalidParameter`] if the layout is invalid (e.g. too large).
    pub fn layout(&self) -> gr_core::Result<BoxLayout> {
        let ghost = ccz4::kernel(Ricci::Metric).info().ghost();
        let half = 0.5 * self.dx * (self.box_size.saturating_sub(1)) as f64;
        let c = self.centre;
        let origin = [c[0] + 2.0 * self.mass, c[1] - half, c[2] - half];
        BoxLayout::tiled(
            origin,
            self.dx,
            self.box_size,
            ghost,
            [self.boxes as usize, 1, 1],
        )
    }
}

/// Parses `x,y,z` into three finite numbers (a clap value parser).
fn point3(s: &str) -> std::result::Result<[f64; 3], String> {
    let parts: Vec<&str> = s.split(',').collect();
    if parts.len() != 3 {
        return Err(format!("`{s}` is not three numbers x,y,z"));
    }
    let mut p = [0.0; 3];
    for (v, t) in p.iter_mut().zip(&parts) {
        *v = t
            .trim()
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| format!("`{t}` in `{s}` is not a finite number"))?;
    }
    Ok(p)
}

/// Samples a Schwarzschild black hole (Kerr–Schild coordinates, [`Gauge::Metric`]) onto the
/// layout of `args` ([`SchwarzschildArgs::layout`]). The layout keeps every point at
/// `r >= 2M`; as a safety net, a point closer than `M/10` to the singularity would be an
/// error rather than a huge value.
///
/// # Errors
/// [`CliError::Generate`] if the parameters or the layout are invalid or a box reaches the
/// singularity.
pub fn schwarzschild(args: &SchwarzschildArgs) -> Result<(BoxLayout, SampledBoxes)> {
    let what = || format!("Schwarzschild black hole (M = {})", args.mass);
    let generate = || -> gr_core::Result<(BoxLayout, SampledBoxes)> {
        let layout = args.layout()?;
        let bh = KerrSchild::builder(args.mass).centre(args.centre).build()?;
        let data = MetricInitialData::new(bh, Gauge::Metric);
        let sampled = sample_boxes(&data, &layout, &Excision::error(0.1 * args.mass))?;
        Ok((layout, sampled))
    };
    generate().map_err(|source: GrError| CliError::Generate {
        what: what(),
        source,
    })
}

/// Runs `gr generate schwarzschild`: samples the data, writes the GRTL file and a short
/// description (with the `gr constraints` command that reads it back) to `out`.
///
/// # Errors
/// [`CliError::Generate`], [`CliError::Write`] or [`CliError::Report`].
pub fn run_schwarzschild(args: &SchwarzschildArgs, out: &mut dyn Write) -> Result<SampledBoxes> {
    let (layout, sampled) = schwarzschild(args)?;
    grtl::write(&args.output, &sampled.boxes).map_err(|source| CliError::Write {
        path: args.output.clone(),
        source,
    })?;
    let fmt3 = |p: &[f64; 3]| format!("({}, {}, {})", p[0], p[1], p[2]);
    let origins: Vec<String> = sampled.origins.iter().map(fmt3).collect();
    let n = layout.n;
    let report = format!(
        "wrote {out_path}: Schwarzschild black hole of mass M = {m} at {c} in Kerr-Schild \
         coordinates (horizon r = 2M = {h})\n  {nb} box(es) of {n}^3 points x 25 CCZ4 \
         variables, dx = {dx}, interiors tiled along +x; first point of each box: {o}\n  \
         next: gr constraints {out_path} --dx {dx} --box-size {n}\n",
        out_path = args.output.display(),
        m = args.mass,
        c = fmt3(&args.centre),
        h = 2.0 * args.mass,
        nb = sampled.origins.len(),
        dx = layout.dx,
        o = origins.join(", "),
    );
    out.write_all(report.as_bytes()).map_err(CliError::Report)?;
    Ok(sampled)
}

/// Runs a `gr generate` subcommand.
///
/// # Errors
/// As [`run_schwarzschild`].
pub fn run(cmd: &GenerateCommand, out: &mut dyn Write) -> Result<SampledBoxes> {
    match cmd {
        GenerateCommand::Schwarzschild(args) => run_schwarzschild(args, out),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn point3_parses_and_rejects() {
        assert_eq!(point3("1,-2.5, 3"), Ok([1.0, -2.5, 3.0]));
        assert!(point3("1,2").is_err());
        assert!(point3("1,2,x").is_err());
        assert!(point3("1,2,inf").is_err());
    }

    #[test]
    fn default_layout_starts_at_the_horizon() {
        let args = SchwarzschildArgs::with_defaults("x.dat".into());
        let l = args.layout().unwrap();
        assert_eq!(l.step, 12);
        assert_eq!(l.origin, [2.0, -0.75, -0.75]);
        assert_eq!(l.box_origin(1), Some([2.0 + 1.2, -0.75, -0.75]));
        let (_, s) = schwarzschild(&args).unwrap();
        assert_eq!(s.boxes.n_boxes(), 2);
        assert_eq!(s.boxes.n(), 16);
    }
}
