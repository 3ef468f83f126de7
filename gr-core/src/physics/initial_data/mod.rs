//! Analytic CCZ4 initial data: black holes and an exact vacuum test slice.
//!
//! # Conventions (GRChombo)
//!
//! * `γ_ij = h_ij / χ`, `det h = 1`, so `χ = det(γ)^(-1/3)`;
//! * `K_ij = A_ij / χ + γ_ij K / 3` with `A_ij` trace-free (`h^ij A_ij = 0`);
//! * extrinsic-curvature sign `∂_t γ_ij = −2 α K_ij + D_i β_j + D_j β_i`, i.e.
//!   `K_ij = (D_i β_j + D_j β_i − ∂_t γ_ij) / (2α)` (`K > 0` on the Kerr–Schild slice);
//! * `Γ^i = h^jk Γ̃^i_jk = −∂_j h^ij` (the two agree because `det h = 1`), evaluated from the
//!   **exact** derivative of `h^ij` by dual numbers;
//! * `Θ = 0`, `B^i = 0`; lapse and shift are a [`Gauge`] choice;
//! * the shift is stored with its index up (`shift1..3` = `β^i`).
//!
//! # Two ways to define data
//!
//! * [`Spacetime`]: a 4-metric `g_μν(t, x, y, z)` written once, generic over num-dual's dual
//!   numbers ([`DualScalar`]). [`adm_from_metric`] differentiates it exactly at `t = 0` and
//!   returns the ADM quantities ([`AdmSlice`]); [`ccz4_from_adm`] turns them into the 25 CCZ4
//!   variables. [`MetricInitialData`] wraps a spacetime and a gauge into [`InitialData`].
//!   Implemented here: [`KerrSchild`] (Schwarzschild / Kerr, optionally boosted with a
//!   [`LorentzBoost`]), [`GraphSlice`] (a slice `t = g(x)` of Minkowski space) and
//!   [`BrillLindquist`] (a static carrier metric of its initial slice).
//! * [`GaugeWave`], [`LinearWave`]: the exact solutions of the standard code tests, at any
//!   time (the `t = 0` slice is the solution at `t0`).
//! * [`BowenYorkBinary`]: boosted punctures with GRTeclyn's approximate conformal factor
//!   (its `BinaryBH` initial data), in closed form.
//! * [`InitialData`]: anything that gives the CCZ4 variables at a point. [`BrillLindquist`]
//!   implements it in closed form (`h = δ`, `Γ = 0` exactly).
//!
//! [`sample_boxes`] evaluates initial data on a [`BoxLayout`] of boxes (in parallel over
//! boxes), with an [`Excision`] rule for points near a singularity.
//!
//! Exactness: every derivative is taken by forward-mode dual numbers (num-dual), never by
//! finite differences, so the data are exact to rounding. Because all functions are generic
//! over [`DualScalar`], they can be nested (e.g. `adm_from_metric::<_, Dual64>` gives the
//! derivatives of `K_ij` and the second derivatives of `γ_ij`), which the tests use to check
//! the Hamiltonian and momentum constraints exactly.

mod adm;
mod apples;
mod bowen_york;
mod brill_lindquist;
mod graph_slice;
mod kerr_schild;
mod sampling;

pub use adm::{adm_from_metric, adm_from_metric_regularised, ccz4_from_adm, AdmSlice};
pub use apples::{GaugeWave, LinearWave};
pub use bowen_york::{BinaryLapse, BoostedPuncture, BowenYorkBinary, MIN_PUNCTURE_DISTANCE};
pub use brill_lindquist::{BrillLindquist, Puncture};
pub use graph_slice::{GraphSlice, HeightFunction, StandardGraphHeight};
pub use kerr_schild::{KerrSchild, KerrSchildBuilder, LorentzBoost};
pub use sampling::{sample_boxes, BoxLayout, Excision, ExcisionPolicy, SampledBoxes};

use num_dual::DualNum;

use crate::boxes::CCZ4_VARS;
use crate::error::{GrError, Result};

/// A real scalar or a (nested) dual number over `f64`: the number type every metric function
/// is generic over, so that it can be differentiated exactly.
///
/// Blanket-implemented for every num-dual type with `f64` underneath (`f64`, `Dual64`,
/// `Dual<Dual64>`, `HyperDual64`, `Dual2_64`, ...). Constants are written `D::from(2.0)`;
/// arithmetic with `f64` works on the right (`x * 2.0`, not `2.0 * x`).
pub trait DualScalar: DualNum<Primitive = f64> + Copy + Send + Sync {}

impl<T: DualNum<Primitive = f64> + Copy + Send + Sync> DualScalar for T {}

/// A spacetime given by its 4-metric `g_μν(t, x, y, z)` in coordinates whose `t = 0` slice is
/// the initial slice.
pub trait Spacetime {
    /// The covariant metric `g_μν` at `x = (t, x, y, z)`, index 0 = `t`. Only the upper
    /// triangle (`μ ≤ ν`) is read. Must be written generically so that dual numbers carry
    /// exact derivatives through it.
    fn metric<D: DualScalar>(&self, x: [D; 4]) -> [[D; 4]; 4];

    /// A measure of the distance of the point `x` of the `t = 0` slice from the nearest
    /// singularity or puncture, compared with [`Excision::radius`] by [`sample_boxes`].
    /// `f64::INFINITY` (the default) for a regular spacetime.
    fn singularity_distance(&self, x: [f64; 3]) -> f64 {
        let _ = x;
        f64::INFINITY
    }

    /// The metric with its singularities regularised at distance `r_min` (used for
    /// [`ExcisionPolicy::Clamp`]): finite everywhere, equal to [`Spacetime::metric`] where
    /// [`Spacetime::singularity_distance`] `≥ r_min`. The default is the metric itself.
    fn metric_regularised<D: DualScalar>(&self, x: [D; 4], r_min: f64) -> [[D; 4]; 4] {
        let _ = r_min;
        self.metric(x)
    }
}

/// How the lapse and shift of the CCZ4 state are chosen (they are gauge, and do not enter the
/// constraints).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Gauge {
    /// The lapse `α` and shift `β^i` of the 4-metric at `t = 0`.
    #[default]
    Metric,
    /// `α = 1`, `β^i = 0` (the gauge stored in the shared graph-slice files).
    UnitLapseZeroShift,
    /// The "pre-collapsed" lapse `α = √χ` (`= ψ^-2` for conformally flat data), `β^i = 0`.
    PreCollapsed,
}

/// The 25 CCZ4 variables at one point, named (see [`CCZ4_VARS`] for the storage order).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Ccz4Point {
    /// Conformal factor `χ = det(γ)^(-1/3)`.
    pub chi: f64,
    /// Conformal metric `h_ij = χ γ_ij` (symmetric, `det h = 1`).
    pub h: [[f64; 3]; 3],
    /// Trace of the extrinsic curvature, `K = γ^ij K_ij`.
    pub k: f64,
    /// Trace-free conformal extrinsic curvature `A_ij = χ (K_ij − γ_ij K / 3)`.
    pub a: [[f64; 3]; 3],
    /// The Z4 scalar `Θ` (0 for initial data).
    pub theta: f64,
    /// The conformal connection functions `Γ^i = −∂_j h^ij`.
    pub gamma: [f64; 3],
    /// The lapse `α`.
    pub lapse: f64,
    /// The shift `β^i` (index up).
    pub shift: [f64; 3],
    /// The auxiliary gauge variable `B^i` (0 for initial data).
    pub b: [f64; 3],
}

impl Ccz4Point {
    /// The time-symmetric, conformally flat point with conformal factor `psi`: `χ = ψ⁻⁴`,
    /// `h_ij = δ_ij`, the lapse of `gauge` (`ψ⁻²` for [`Gauge::Metric`] and
    /// [`Gauge::PreCollapsed`], 1 for [`Gauge::UnitLapseZeroShift`]), everything else 0.
    ///
    /// # Errors
    /// [`GrError::InvalidParameter`] named `what`, giving the point `at`, where `χ` is not
    /// finite and > 0 (at a puncture).
    pub fn conformally_flat(psi: f64, gauge: Gauge, at: [f64; 3], what: &str) -> Result<Self> {
        let chi = psi.powi(-4);
        if !(chi.is_finite() && chi > 0.0) {
            return Err(GrError::InvalidParameter {
                name: what.into(),
                why: format!(
                    "at (x, y, z) = ({}, {}, {}): chi = psi^-4 = {chi} (a puncture?)",
                    at[0], at[1], at[2]
                ),
            });
        }
        let lapse = match gauge {
            Gauge::Metric | Gauge::PreCollapsed => psi.powi(-2),
            Gauge::UnitLapseZeroShift => 1.0,
        };
        Ok(Ccz4Point {
            chi,
            h: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            lapse,
            ..Ccz4Point::default()
        })
    }

    /// The 25 values in the order of [`CCZ4_VARS`] (`chi, h11, h12, h13, h22, h23, h33, K,
    /// A11, ..., A33, Theta, Gamma1..3, lapse, shift1..3, B1..3`).
    #[must_use]
    pub fn to_array(&self) -> [f64; 25] {
        let (h, a) = (&self.h, &self.a);
        [
            self.chi,
            h[0][0],
            h[0][1],
            h[0][2],
            h[1][1],
            h[1][2],
            h[2][2],
            self.k,
            a[0][0],
            a[0][1],
            a[0][2],
            a[1][1],
            a[1][2],
            a[2][2],
            self.theta,
            self.gamma[0],
            self.gamma[1],
            self.gamma[2],
            self.lapse,
            self.shift[0],
            self.shift[1],
            self.shift[2],
            self.b[0],
            self.b[1],
            self.b[2],
        ]
    }

    /// The inverse of [`Ccz4Point::to_array`] (the symmetric `h`, `A` are filled from their
    /// upper triangles).
    #[must_use]
    pub fn from_array(v: &[f64; 25]) -> Self {
        let sym = |o: usize| {
            [
                [v[o], v[o + 1], v[o + 2]],
                [v[o + 1], v[o + 3], v[o + 4]],
                [v[o + 2], v[o + 4], v[o + 5]],
            ]
        };
        Ccz4Point {
            chi: v[0],
            h: sym(1),
            k: v[7],
            a: sym(8),
            theta: v[14],
            gamma: [v[15], v[16], v[17]],
            lapse: v[18],
            shift: [v[19], v[20], v[21]],
            b: [v[22], v[23], v[24]],
        }
    }

    /// The name of entry `i` of [`Ccz4Point::to_array`].
    #[must_use]
    pub fn var_name(i: usize) -> Option<&'static str> {
        CCZ4_VARS.get(i).copied()
    }
}

/// Initial data: the CCZ4 variables at any point of the initial slice.
pub trait InitialData: Sync {
    /// The CCZ4 variables at `x`.
    ///
    /// # Errors
    /// [`crate::GrError::InvalidParameter`] naming the point where the data do not exist
    /// (the slice is not spacelike there, the metric is degenerate, or a value is not finite).
    fn ccz4_at(&self, x: [f64; 3]) -> Result<Ccz4Point>;

    /// See [`Spacetime::singularity_distance`]; `f64::INFINITY` by default.
    fn singularity_distance(&self, x: [f64; 3]) -> f64 {
        let _ = x;
        f64::INFINITY
    }

    /// The CCZ4 variables of the data regularised at distance `r_min` from the singularities
    /// (see [`Spacetime::metric_regularised`]); the default is [`InitialData::ccz4_at`].
    ///
    /// # Errors
    /// As [`InitialData::ccz4_at`].
    fn ccz4_regularised(&self, x: [f64; 3], r_min: f64) -> Result<Ccz4Point> {
        let _ = r_min;
        self.ccz4_at(x)
    }
}

/// A [`Spacetime`] with a [`Gauge`] choice: initial data by the general path
/// ([`adm_from_metric`] then [`ccz4_from_adm`]).
#[derive(Clone, Debug, PartialEq)]
pub struct MetricInitialData<S> {
    /// The spacetime.
    pub spacetime: S,
    /// The lapse and shift to store.
    pub gauge: Gauge,
}

impl<S> MetricInitialData<S> {
    /// Wraps a spacetime with a gauge choice.
    pub fn new(spacetime: S, gauge: Gauge) -> Self {
        MetricInitialData { spacetime, gauge }
    }
}

impl<S: Spacetime + Sync> InitialData for MetricInitialData<S> {
    fn ccz4_at(&self, x: [f64; 3]) -> Result<Ccz4Point> {
        let adm = adm_from_metric(&self.spacetime, x)?;
        Ok(ccz4_from_adm(&adm, self.gauge))
    }

    fn singularity_distance(&self, x: [f64; 3]) -> f64 {
        self.spacetime.singularity_distance(x)
    }

    fn ccz4_regularised(&self, x: [f64; 3], r_min: f64) -> Result<Ccz4Point> {
        let adm = adm_from_metric_regularised(&self.spacetime, x, r_min)?;
        Ok(ccz4_from_adm(&adm, self.gauge))
    }
}
