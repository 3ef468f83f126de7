//! The exact solutions of the standard numerical-relativity code tests ("apples with
//! apples", Alcubierre et al., gr-qc/0305023), as [`Spacetime`]s whose slice `t = 0` is the
//! solution at time `t0` (so that the same type gives the initial data and the exact answer
//! at any later time).

use std::f64::consts::PI;

use super::{DualScalar, Spacetime};

/// The gauge wave: `ds² = −H dt² + H dx² + dy² + dz²`, `H = 1 − A sin(2π (x − t)/d)`, a flat
/// spacetime in coordinates that are harmonic, so that the evolution keeps it exactly with
/// harmonic slicing (`∂_t α = −α² K`: `lapse_coeff = 1`, `lapse_power = 2`) and zero shift.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GaugeWave {
    /// `A`.
    pub amplitude: f64,
    /// `d`, the wavelength along x.
    pub wavelength: f64,
    /// The time of the slice `t = 0`.
    pub t0: f64,
}

impl Spacetime for GaugeWave {
    fn metric<D: DualScalar>(&self, x: [D; 4]) -> [[D; 4]; 4] {
        let phase = (x[1] - x[0] - self.t0) * (2.0 * PI / self.wavelength);
        let h = D::from(1.0) - phase.sin() * self.amplitude;
        let (z, one) = (D::from(0.0), D::from(1.0));
        [[-h, z, z, z], [z, h, z, z], [z, z, one, z], [z, z, z, one]]
    }
}

/// The linear gravitational wave along x: `ds² = −dt² + dx² + (1 + b) dy² + (1 − b) dz²`,
/// `b = A sin(2π (x − t)/d)`, a solution of the linearised equations (the error of the full
/// ones is `O(A²)`: the test takes `A = 10⁻⁸`), with lapse 1 and zero shift in any slicing
/// (`K = 0`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LinearWave {
    /// `A`.
    pub amplitude: f64,
    /// `d`, the wavelength along x.
    pub wavelength: f64,
    /// The time of the slice `t = 0`.
    pub t0: f64,
}

impl Spacetime for LinearWave {
    fn metric<D: DualScalar>(&self, x: [D; 4]) -> [[D; 4]; 4] {
        let phase = (x[1] - x[0] - self.t0) * (2.0 * PI / self.wavelength);
        let b = phase.sin() * self.amplitude;
        let (z, one) = (D::from(0.0), D::from(1.0));
        [
            [-one, z, z, z],
            [z, one, z, z],
            [z, z, one + b, z],
            [z, z, z, one - b],
        ]
    }
}
