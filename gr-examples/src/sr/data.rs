//! Data that needs no download: CCZ4 states of black holes sampled on coarse boxes, and the
//! same region at the interpolated (fine) resolution as ground truth.
//!
//! A [`Scenario`] is a spacetime family with one free total mass `M`: a single black hole in
//! Kerr–Schild form (spinning and boosted, so that `K` and `A_ij` are non-trivial) or a
//! Brill–Lindquist binary (two punctures with a fixed mass ratio and separation), or that
//! binary inside a scalar-field cloud ([`ScalarCloud`], for the scalar-field formulations). A
//! [`Region`] is a tiled block of cubic boxes with 2 ghost points per face. [`generate`]
//! samples the scenario at mass `M` on the region at spacing `dx` (the coarse input) and on
//! the output grid of an [`Interp`] (spacing `dx / F`, the origin that
//! [`Interp::output_origin`] gives) as the labels.

use gr_core::initial_data::{
    sample_boxes, BoxLayout, BrillLindquist, Excision, KerrSchild, MetricInitialData, SampledBoxes,
};
use gr_core::{Boxes, Gauge, GrError, Interp, Result};
use ndarray::{s, Array5};
use serde::{Deserialize, Serialize};

use super::physics::Physics;
use super::scalar_cloud::{momentum_for_density, ScalarCloud};
use super::SrError;
use crate::formulations::Formulation;
use crate::scalar_field::FIELD_VARS;

/// Ghost points per face of every box (the 4th-order stencils of the constraints).
pub const GHOST: usize = 2;

/// A family of black-hole spacetimes with one free total mass.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Scenario {
    /// One black hole in Kerr–Schild coordinates centred at the origin, with dimensionless
    /// spin `a/M` about z and boost velocity `velocity` (units of c).
    KerrSchild {
        /// Dimensionless spin `a/M`, in `[0, 1)`.
        spin: f64,
        /// Boost velocity, `|v| < 1`.
        velocity: [f64; 3],
    },
    /// Two punctures on the x axis at `±separation/2`, masses `q/(1+q)·M` and `1/(1+q)·M`.
    BrillLindquist {
        /// Mass ratio `q = m1/m2 > 0`.
        mass_ratio: f64,
        /// Coordinate distance between the punctures.
        separation: f64,
    },
    /// The Brill–Lindquist binary inside a time-symmetric scalar-field cloud
    /// ([`ScalarCloud`]: `φ = 0`, `Π` from the Hamiltonian constraint), for the
    /// scalar-field formulations.
    ScalarCloud {
        /// Mass ratio `q = m1/m2 > 0` of the punctures.
        mass_ratio: f64,
        /// Coordinate distance between the punctures.
        separation: f64,
        /// The cloud's Plummer parameter `B ≥ 0` (its ADM mass is `2B`).
        cloud_mass: f64,
        /// The cloud's width `σ > 0`.
        cloud_width: f64,
        /// The cloud's centre.
        cloud_centre: [f64; 3],
    },
}

impl Scenario {
    /// Checks that the scenario's data satisfy the constraints of `physics` in the
    /// continuum: vacuum data (with `φ = Π = 0`) satisfy every formulation's; the scalar
    /// cloud carries a scalar field, so needs a scalar-field formulation, and one whose
    /// couplings it satisfies (not Horndeski's `g3`, not the Gauss–Bonnet `lambda_GB`).
    ///
    /// # Errors
    /// [`SrError::Config`] naming the combination and what to change.
    pub fn check_physics(&self, physics: &Physics) -> crate::sr::Result<()> {
        if !matches!(self, Scenario::ScalarCloud { .. }) {
            return Ok(());
        }
        let f = physics.formulation();
        if f == Formulation::CCZ4 {
            return Err(SrError::Config(
                "data.scenario = \"scalar-cloud\" carries a scalar field: set data.formulation \
                 to \"scalar-field\", \"horndeski\" or \"gauss-bonnet\""
                    .into(),
            ));
        }
        for coupling in ["g3", "lambda_GB"] {
            let v = physics.value(coupling);
            if v != 0.0 {
                return Err(SrError::Config(format!(
                    "data.params.{coupling} = {v}: the scalar-cloud data satisfy the {} \
                     constraints only with {coupling} = 0 (the coupling adds a momentum \
                     density along the gradient of Pi)",
                    f.name()
                )));
            }
        }
        Ok(())
    }
}

impl Default for Scenario {
    fn default() -> Self {
        Scenario::KerrSchild {
            spin: 0.5,
            velocity: [0.0, 0.2, 0.0],
        }
    }
}

/// A tiled block of boxes: `boxes` boxes of `box_size³` points (ghosts included) at spacing
/// `dx`, the first (ghost) point of box 0 at `origin`; neighbouring interiors abut. Keys left
/// out of a config file take the values of [`Region::default`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Region {
    /// Position of point (0, 0, 0) of box 0.
    pub origin: [f64; 3],
    /// Coarse grid spacing.
    pub dx: f64,
    /// Points per box edge, ghosts included (the interpolation needs at least 6).
    pub box_size: usize,
    /// Boxes along x, y, z.
    pub boxes: [usize; 3],
}

impl Default for Region {
    fn default() -> Self {
        Region {
            origin: [1.25, -0.5, -0.5],
            dx: 1.0 / 16.0,
            box_size: 16,
            boxes: [2, 1, 1],
        }
    }
}

impl Region {
    /// The coarse layout.
    ///
    /// # Errors
    /// [`GrError::InvalidParameter`] for a bad spacing, box size or box count.
    pub fn layout(&self) -> Result<BoxLayout> {
        BoxLayout::tiled(self.origin, self.dx, self.box_size, GHOST, self.boxes)
    }
}

/// Coarse boxes and their ground truth on the fine grid.
#[derive(Clone, Debug)]
pub struct Sample {
    /// The total mass the data were made with.
    pub mass: f64,
    /// The coarse boxes (the model's input), spacing [`Region::dx`].
    pub coarse: Boxes,
    /// The exact data on the interpolation's output grid of every box (the labels).
    pub truth: Boxes,
    /// Spacing of the fine grid, `dx / F`.
    pub fine_dx: f64,
}

/// Points closer than this to a singularity (in units of the mass) are refused: the data
/// there are not smooth on any grid used here.
pub const EXCISION_RADIUS_OVER_M: f64 = 0.25;

/// Samples `scenario` at total mass `mass` on `region` (coarse) and on the output grid of
/// `interp` (truth); without an interpolation (factor 1) the truth is the coarse data. The
/// boxes hold the variables of `physics` ([`Physics::vars`]): for a scalar-field formulation
/// `phi` and `Pi` follow the CCZ4 variables (zero for the vacuum scenarios).
///
/// # Errors
/// [`SrError::Config`] for a scenario that `physics` cannot use ([`Scenario::check_physics`]);
/// [`GrError::InvalidParameter`] for a bad mass, scenario or region, or a grid point within
/// [`EXCISION_RADIUS_OVER_M`]` · M` of a singularity (the message names the point); the errors
/// of [`sample_boxes`].
pub fn generate(
    scenario: &Scenario,
    mass: f64,
    region: &Region,
    interp: Option<&Interp>,
    physics: &Physics,
) -> crate::sr::Result<Sample> {
    scenario.check_physics(physics)?;
    if !(mass.is_finite() && mass > 0.0) {
        return Err(GrError::InvalidParameter {
            name: "mass".into(),
            why: format!("{mass} must be finite and > 0"),
        }
        .into());
    }
    let coarse = region.layout()?;
    let fine = match interp {
        Some(i) => BoxLayout {
            origin: i.output_origin(region.origin, region.dx),
            dx: i.output_dx(region.dx),
            n: i.output_len(region.box_size)?,
            boxes: region.boxes,
            step: i.factor() * coarse.step,
        },
        None => coarse,
    };
    fine.validate()?;
    let excision = Excision::error(EXCISION_RADIUS_OVER_M * mass);
    let mut cloud = None;
    let (c, t) = match *scenario {
        Scenario::KerrSchild { spin, velocity } => {
            let bh = KerrSchild::builder(mass)
                .spin(spin * mass)
                .velocity(velocity)
                .build()?;
            let data = MetricInitialData::new(bh, Gauge::Metric);
            (
                sample_boxes(&data, &coarse, &excision)?,
                sample_boxes(&data, &fine, &excision)?,
            )
        }
        Scenario::BrillLindquist {
            mass_ratio,
            separation,
        } => {
            let data = binary(mass, mass_ratio, separation)?;
            (
                sample_boxes(&data, &coarse, &excision)?,
                sample_boxes(&data, &fine, &excision)?,
            )
        }
        Scenario::ScalarCloud {
            mass_ratio,
            separation,
            cloud_mass,
            cloud_width,
            cloud_centre,
        } => {
            let data = ScalarCloud::new(
                binary(mass, mass_ratio, separation)?,
                cloud_mass,
                cloud_width,
                cloud_centre,
            )?;
            let sampled = (
                sample_boxes(&data, &coarse, &excision)?,
                sample_boxes(&data, &fine, &excision)?,
            );
            cloud = Some(data);
            sampled
        }
    };
    if physics.formulation() == Formulation::CCZ4 {
        return Ok(Sample {
            mass,
            coarse: c.boxes,
            truth: t.boxes,
            fine_dx: fine.dx,
        });
    }
    // Π of the cloud from the energy density the Hamiltonian constraint needs; 0 in vacuum.
    let momentum = |x: [f64; 3]| match &cloud {
        Some(d) => {
            momentum_for_density(d.g_rho(x) / physics.value("G_Newton"), physics.value("g2"))
        }
        None => Ok(0.0),
    };
    Ok(Sample {
        mass,
        coarse: with_scalar_field(c, &coarse, momentum)?,
        truth: with_scalar_field(t, &fine, momentum)?,
        fine_dx: fine.dx,
    })
}

/// The Brill–Lindquist binary of total mass `mass` (pre-collapsed lapse).
fn binary(mass: f64, mass_ratio: f64, separation: f64) -> Result<BrillLindquist> {
    if !(mass_ratio.is_finite() && mass_ratio > 0.0 && separation.is_finite()) {
        return Err(GrError::InvalidParameter {
            name: "Brill–Lindquist scenario".into(),
            why: format!(
                "mass_ratio = {mass_ratio} must be finite and > 0, separation = {separation} \
                 finite"
            ),
        });
    }
    let m1 = mass * mass_ratio / (1.0 + mass_ratio);
    let h = separation / 2.0;
    Ok(
        BrillLindquist::binary(m1, [h, 0.0, 0.0], mass - m1, [-h, 0.0, 0.0])?
            .with_gauge(Gauge::PreCollapsed),
    )
}

/// The sampled CCZ4 boxes followed by `phi = 0` and `Pi = momentum(x)` at every point of
/// `layout`.
fn with_scalar_field(
    sampled: SampledBoxes,
    layout: &BoxLayout,
    momentum: impl Fn([f64; 3]) -> Result<f64>,
) -> Result<Boxes> {
    let b = sampled.boxes;
    let (nb, nv, n) = (b.n_boxes(), b.vars.len(), b.n());
    let mut data = Array5::<f64>::zeros((nb, nv + 2, n, n, n));
    data.slice_mut(s![.., ..nv, .., .., ..]).assign(&b.data);
    for (bi, o) in sampled.origins.iter().enumerate() {
        for ((i, j, k), v) in data
            .slice_mut(s![bi, nv + 1, .., .., ..])
            .indexed_iter_mut()
        {
            let d = layout.dx;
            *v = momentum([
                o[0] + d * i as f64,
                o[1] + d * j as f64,
                o[2] + d * k as f64,
            ])?;
        }
    }
    let mut vars = b.vars;
    vars.extend(FIELD_VARS.iter().map(|v| (*v).to_string()));
    Boxes::new(data, vars)
}
