//! Schwarzschild and Kerr black holes in Cartesian Kerr–Schild coordinates, optionally
//! boosted and displaced.

use super::{DualScalar, Spacetime};
use crate::error::{GrError, Result};

fn invalid(name: &str, why: String) -> GrError {
    GrError::InvalidParameter {
        name: name.into(),
        why,
    }
}

fn check_finite3(name: &str, v: [f64; 3]) -> Result<()> {
    if v.iter().all(|c| c.is_finite()) {
        Ok(())
    } else {
        Err(invalid(name, format!("{v:?} is not finite")))
    }
}

/// A Lorentz boost with velocity `v` (`|v| < 1`) about a centre `c`: the map from lab
/// coordinates `X = (t, x)` to rest coordinates `X' = Λ(v) (X − (0, c))`,
///
/// `t' = γ (t − v·x̃)`, `x̃' = x̃ + γ²/(1+γ) (v·x̃) v − γ v t`, with `x̃ = x − c`,
///
/// so an object at rest at the origin of `X'` moves in the lab along `x = c + v t`. A metric
/// given in rest coordinates becomes `g_μν(X) = Λ^α_μ Λ^β_ν g'_αβ(X')` in the lab.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LorentzBoost {
    velocity: [f64; 3],
    centre: [f64; 3],
    /// `lambda[α][μ] = Λ^α_μ`.
    lambda: [[f64; 4]; 4],
    identity: bool,
}

impl Default for LorentzBoost {
    fn default() -> Self {
        Self::identity()
    }
}

impl LorentzBoost {
    /// No boost and no displacement.
    #[must_use]
    pub fn identity() -> Self {
        let mut lambda = [[0.0; 4]; 4];
        for (i, row) in lambda.iter_mut().enumerate() {
            row[i] = 1.0;
        }
        LorentzBoost {
            velocity: [0.0; 3],
            centre: [0.0; 3],
            lambda,
            identity: true,
        }
    }

    /// The boost with velocity `velocity` about `centre`.
    ///
    /// # Errors
    /// [`GrError::InvalidParameter`] if a component is not finite or `|v| ≥ 1`.
    pub fn new(velocity: [f64; 3], centre: [f64; 3]) -> Result<Self> {
        check_finite3("boost velocity", velocity)?;
        check_finite3("centre", centre)?;
        let v2: f64 = velocity.iter().map(|c| c * c).sum();
        if v2 >= 1.0 {
            return Err(invalid(
                "boost velocity",
                format!("|v| = {} must be < 1 (units of c)", v2.sqrt()),
            ));
        }
        let g = 1.0 / (1.0 - v2).sqrt();
        let f = g * g / (1.0 + g); // = (γ − 1)/v², regular at v = 0
        let mut lambda = [[0.0; 4]; 4];
        lambda[0][0] = g;
        for i in 0..3 {
            lambda[0][i + 1] = -g * velocity[i];
            lambda[i + 1][0] = -g * velocity[i];
            for j in 0..3 {
                lambda[i + 1][j + 1] =
                    f * velocity[i] * velocity[j] + if i == j { 1.0 } else { 0.0 };
            }
        }
        Ok(LorentzBoost {
            velocity,
            centre,
            lambda,
            identity: v2 == 0.0,
        })
    }

    /// The velocity `v`.
    #[must_use]
    pub fn velocity(&self) -> [f64; 3] {
        self.velocity
    }

    /// The centre `c` (the position of the rest-frame origin at lab time 0).
    #[must_use]
    pub fn centre(&self) -> [f64; 3] {
        self.centre
    }

    /// Rest coordinates `X'` of the lab point `X = (t, x, y, z)`.
    #[must_use]
    pub fn to_rest<D: DualScalar>(&self, x: [D; 4]) -> [D; 4] {
        let y = [
            x[0],
            x[1] - self.centre[0],
            x[2] - self.centre[1],
            x[3] - self.centre[2],
        ];
        if self.identity {
            return y;
        }
        let mut out = [D::from(0.0); 4];
        for (a, o) in out.iter_mut().enumerate() {
            for (m, ym) in y.iter().enumerate() {
                *o += *ym * self.lambda[a][m];
            }
        }
        out
    }

    /// The lab components `g_μν = Λ^α_μ Λ^β_ν g'_αβ` of a metric with rest components `g'`.
    #[must_use]
    pub fn metric_to_lab<D: DualScalar>(&self, rest: [[D; 4]; 4]) -> [[D; 4]; 4] {
        if self.identity {
            return rest;
        }
        let l = &self.lambda;
        // t[α][ν] = Σ_β g'_αβ Λ^β_ν
        let mut t = [[D::from(0.0); 4]; 4];
        for a in 0..4 {
            for n in 0..4 {
                for b in 0..4 {
                    t[a][n] += rest[a][b] * l[b][n];
                }
            }
        }
        let mut out = [[D::from(0.0); 4]; 4];
        for m in 0..4 {
            for n in m..4 {
                let mut s = D::from(0.0);
                for a in 0..4 {
                    s += t[a][n] * l[a][m];
                }
                out[m][n] = s;
                out[n][m] = s;
            }
        }
        out
    }
}

/// A Kerr (or, with spin 0, Schwarzschild) black hole of mass `M` and spin parameter `a`
/// (angular momentum `J = M a` along `+z` in the rest frame) in Cartesian Kerr–Schild
/// coordinates, `g = η + 2 H l ⊗ l` with
///
/// `H = M r³ / (r⁴ + a² z²)`, `l_μ = (1, (r x + a y)/(r² + a²), (r y − a x)/(r² + a²), z/r)`,
/// and `r` the Kerr–Schild radius, `r⁴ − (ρ² − a²) r² − a² z² = 0` (`ρ² = x² + y² + z²`),
///
/// all in rest coordinates `X'` of a [`LorentzBoost`] (velocity `v`, centre `c`). This is the
/// ingoing form, regular across the future horizon; on the `t = 0` slice `α = (1 + 2H)^(-1/2)`,
/// `β_i = 2H l_i` and, for `a = 0` and no boost, `K = 2Mα³/r² (1 + 3M/r) > 0`.
///
/// [`Spacetime::singularity_distance`] is the Kerr–Schild radius `r` of the rest-frame
/// position at lab time 0 (for `a = 0`: the rest-frame distance from the centre, i.e. an
/// ellipsoid contracted by `1/γ` along `v` in the lab). `r = 0` is the disc `ρ ≤ a` in
/// `z = 0` whose rim is the ring singularity; the Kerr–Schild form is singular (not smooth)
/// across that disc, so points with small `r` must be excised. The regularised metric
/// ([`Spacetime::metric_regularised`]) is unchanged where `r ≥ r_min`; where `r < r_min` it
/// replaces `r` by `r_min` in `H` and `l` and rescales the spatial part of `l` to unit length
/// (so that `l` stays null and the slice spacelike: `α = (1 + 2H)^(-1/2)`); exactly at the
/// centre (`l` spatial = 0) it takes `l = (1, 0, 0, 1)`. These fill values are finite but do
/// not satisfy the constraints.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct KerrSchild {
    mass: f64,
    spin: f64,
    boost: LorentzBoost,
}

/// Builder of a [`KerrSchild`] black hole; see [`KerrSchild::builder`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct KerrSchildBuilder {
    mass: f64,
    spin: f64,
    velocity: [f64; 3],
    centre: [f64; 3],
}

impl KerrSchildBuilder {
    /// The spin parameter `a = J/M` (a length, `|a| ≤ M`; the spin axis is `+z` for `a > 0`).
    #[must_use]
    pub fn spin(mut self, a: f64) -> Self {
        self.spin = a;
        self
    }

    /// The velocity of the black hole in the lab frame (`|v| < 1`); default 0.
    #[must_use]
    pub fn velocity(mut self, v: [f64; 3]) -> Self {
        self.velocity = v;
        self
    }

    /// The position of the black hole at lab time 0; default the origin.
    #[must_use]
    pub fn centre(mut self, c: [f64; 3]) -> Self {
        self.centre = c;
        self
    }

    /// Checks the parameters and builds the black hole.
    ///
    /// # Errors
    /// [`GrError::InvalidParameter`] unless `M > 0`, `|a| ≤ M`, `|v| < 1` and every value is
    /// finite.
    pub fn build(self) -> Result<KerrSchild> {
        if !(self.mass.is_finite() && self.mass > 0.0) {
            return Err(invalid(
                "mass",
                format!("{} must be finite and > 0", self.mass),
            ));
        }
        if !(self.spin.is_finite() && self.spin.abs() <= self.mass) {
            return Err(invalid(
                "spin",
                format!(
                    "a = {} must be finite with |a| <= M = {} (|a| > M is a naked singularity)",
                    self.spin, self.mass
                ),
            ));
        }
        let boost = LorentzBoost::new(self.velocity, self.centre)?;
        Ok(KerrSchild {
            mass: self.mass,
            spin: self.spin,
            boost,
        })
    }
}

impl KerrSchild {
    /// A builder for a black hole of mass `mass` (spin 0, at rest at the origin unless set).
    #[must_use]
    pub fn builder(mass: f64) -> KerrSchildBuilder {
        KerrSchildBuilder {
            mass,
            spin: 0.0,
            velocity: [0.0; 3],
            centre: [0.0; 3],
        }
    }

    /// A Schwarzschild black hole of mass `mass` at rest at the origin.
    ///
    /// # Errors
    /// As [`KerrSchildBuilder::build`].
    pub fn schwarzschild(mass: f64) -> Result<Self> {
        Self::builder(mass).build()
    }

    /// A Kerr black hole of mass `mass` and spin parameter `spin` at rest at the origin.
    ///
    /// # Errors
    /// As [`KerrSchildBuilder::build`].
    pub fn kerr(mass: f64, spin: f64) -> Result<Self> {
        Self::builder(mass).spin(spin).build()
    }

    /// The mass `M`.
    #[must_use]
    pub fn mass(&self) -> f64 {
        self.mass
    }

    /// The spin parameter `a`.
    #[must_use]
    pub fn spin(&self) -> f64 {
        self.spin
    }

    /// The boost (velocity and centre).
    #[must_use]
    pub fn boost(&self) -> &LorentzBoost {
        &self.boost
    }

    /// The Kerr–Schild radius `r` of rest-frame spatial coordinates `(x, y, z)`.
    #[must_use]
    pub fn ks_radius<D: DualScalar>(&self, x: D, y: D, z: D) -> D {
        let a2 = self.spin * self.spin;
        let w = x * x + y * y + z * z - a2;
        let az2 = z * z * a2;
        let s = (w * w + az2 * 4.0).sqrt();
        // r² = (w + s)/2, written without cancellation for w < 0.
        let r2 = if w.re() >= 0.0 {
            (w + s) * 0.5
        } else {
            az2 * 2.0 / (s - w)
        };
        r2.sqrt()
    }

    /// The rest-frame metric at rest coordinates `xr`, with `r` floored at `r_floor`.
    fn rest_metric<D: DualScalar>(&self, xr: [D; 4], r_floor: f64) -> [[D; 4]; 4] {
        let (x, y, z) = (xr[1], xr[2], xr[3]);
        let a = self.spin;
        let a2 = a * a;
        let mut r = self.ks_radius(x, y, z);
        let clamped = r.re() < r_floor;
        if clamped {
            r = D::from(r_floor);
        }
        let r2 = r * r;
        let hh = r2 * r * self.mass / (r2 * r2 + z * z * a2);
        let inv = (r2 + a2).recip();
        let mut l = [
            D::from(1.0),
            (r * x + y * a) * inv,
            (r * y - x * a) * inv,
            z / r,
        ];
        if clamped {
            // With r ≠ r(x) the spatial l is no longer a unit vector, and the slice could
            // become timelike (α² = (1 − 2H(1 − |l|²)) / (1 + 2H|l|²)); normalising it keeps
            // l null, hence α² = 1/(1 + 2H) > 0 and γ positive definite.
            let norm2 = l[1] * l[1] + l[2] * l[2] + l[3] * l[3];
            if norm2.re() > 1e-300 {
                let inv_norm = norm2.sqrt().recip();
                for c in &mut l[1..] {
                    *c *= inv_norm;
                }
            } else {
                l = [D::from(1.0), D::from(0.0), D::from(0.0), D::from(1.0)];
            }
        }
        let mut g = [[D::from(0.0); 4]; 4];
        for m in 0..4 {
            for n in m..4 {
                let eta = match (m, n) {
                    (0, 0) => -1.0,
                    _ if m == n => 1.0,
                    _ => 0.0,
                };
                let v = hh * l[m] * l[n] * 2.0 + eta;
                g[m][n] = v;
                g[n][m] = v;
            }
        }
        g
    }
}

impl Spacetime for KerrSchild {
    fn metric<D: DualScalar>(&self, x: [D; 4]) -> [[D; 4]; 4] {
        self.boost
            .metric_to_lab(self.rest_metric(self.boost.to_rest(x), 0.0))
    }

    fn singularity_distance(&self, x: [f64; 3]) -> f64 {
        let xr = self.boost.to_rest([0.0, x[0], x[1], x[2]]);
        self.ks_radius(xr[1], xr[2], xr[3])
    }

    fn metric_regularised<D: DualScalar>(&self, x: [D; 4], r_min: f64) -> [[D; 4]; 4] {
        self.boost
            .metric_to_lab(self.rest_metric(self.boost.to_rest(x), r_min))
    }
}
