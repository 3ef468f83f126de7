//! What the network reads and the units it corrects in ([`Inputs`]).
//!
//! The interpolation error is a tiny, high-frequency part of the data (`|x − truth| ~ 1e-5`
//! of values of order one). The paper's network reads `x` itself and so has to learn to
//! amplify fourth differences of its input by ~10⁵ before it can see that error.
//! [`Inputs::Normalised`] gives it that signal directly and label-free, per box `b` and
//! variable `v`:
//!
//! ```text
//! z    = (x − mean x) / std x                        standardised values
//! d    = Σ_axes δ⁴ x / rms(Σ_axes δ⁴ x)              fourth differences, unit RMS
//! unit = rms(Σ_axes δ⁴ x)                            the correction's unit
//! ```
//!
//! with `δ⁴ x_i = x_{i−2} − 4x_{i−1} + 6x_i − 4x_{i+1} + x_{i+2}` (indices clamped at the box
//! faces). At a factor `F > 1` it also reads where each point lies in its coarse cell: the
//! error of interpolation is periodic with period `F` along each axis (it vanishes or is
//! smallest next to the coarse points), and a translation-invariant network cannot tell
//! those phases apart from the data alone. For each axis and harmonic `k = 1 ..= F/2` the
//! *phase channels* are `cos(2πk i/F)` and, where it is not identically zero, `sin(2πk i/F)`
//! of the point's index `i` along that axis: `3(F − 1)` channels, each of mean zero over a
//! period. The network reads `(z, d, phases)` (2V + 3(F − 1) channels) and its output is
//! multiplied by `unit` before the scale `s`, so `s` is dimensionless and one value fits
//! every variable, mass and resolution. A variable that is constant in a box (e.g. `Θ`,
//! `B^i`, or `K` of time-symmetric data) has `unit = 0`: it is never corrected (interpolation
//! reproduces constants exactly).

use ndarray::{s, Array5, ArrayView5, Zip};
use serde::{Deserialize, Serialize};

/// What the network reads (module docs; `ModelConfig::default` reads [`Inputs::Normalised`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Inputs {
    /// The interpolated boxes `x` (V channels); the correction is `s · CNN(x)` (the paper).
    Raw,
    /// Standardised values, normalised fourth differences and, at a factor `F > 1`, the
    /// phase channels (2V + 3(F − 1) channels); the correction is
    /// `s · unit ⊙ CNN(z, d, phases)`.
    Normalised,
}

impl Inputs {
    /// Channels the network reads for boxes of `vars` variables interpolated by `factor`
    /// (1: not interpolated).
    #[must_use]
    pub fn channels(self, vars: usize, factor: usize) -> usize {
        match self {
            Inputs::Raw => vars,
            Inputs::Normalised => 2 * vars + phase_harmonics(factor).len() * 3,
        }
    }
}

/// The phase channels of one axis at `factor`: `(k, sine)` for `cos(2πk i/F)` (`sine`
/// false) or `sin(2πk i/F)` (true), `F − 1` of them.
fn phase_harmonics(factor: usize) -> Vec<(usize, bool)> {
    (1..=factor / 2)
        .flat_map(|k| {
            // sin(2πk i/F) vanishes at every i where 2k = F.
            let sine = 2 * k != factor;
            std::iter::once((k, false)).chain(sine.then_some((k, true)))
        })
        .collect()
}

/// The inputs of [`Inputs::Normalised`] for boxes `x` (axes box, variable, x, y, z)
/// interpolated by `factor`: the features `(z, d, phases)` (axes box, channel, x, y, z; the
/// phase channels by axis, then harmonic) and the units, shape (box, V, 1, 1, 1).
#[must_use]
pub fn normalised(x: ArrayView5<f64>, factor: usize) -> (Array5<f64>, Array5<f64>) {
    let (nb, nv, n) = (x.shape()[0], x.shape()[1], x.shape()[2]);
    let harmonics = phase_harmonics(factor);
    let channels = Inputs::Normalised.channels(nv, factor);
    let mut features = Array5::<f64>::zeros((nb, channels, n, n, n));
    for (h, &(k, sine)) in harmonics.iter().enumerate() {
        let wave = |i: usize| {
            // Reduced mod F first, so that the channel is exactly periodic.
            let angle = std::f64::consts::TAU * ((k * i) % factor) as f64 / factor as f64;
            if sine {
                angle.sin()
            } else {
                angle.cos()
            }
        };
        for axis in 0..3 {
            let c = 2 * nv + axis * harmonics.len() + h;
            for ((_, i, j, l), out) in features.slice_mut(s![.., c, .., .., ..]).indexed_iter_mut()
            {
                *out = wave([i, j, l][axis]);
            }
        }
    }
    let mut units = Array5::<f64>::zeros((nb, nv, 1, 1, 1));
    for b in 0..nb {
        for v in 0..nv {
            let field = x.slice(s![b, v, .., .., ..]);
            let len = field.len() as f64;
            let mean = field.sum() / len;
            let std = (field.iter().map(|a| (a - mean).powi(2)).sum::<f64>() / len).sqrt();
            if std > 0.0 {
                Zip::from(features.slice_mut(s![b, v, .., .., ..]))
                    .and(&field)
                    .for_each(|z, &a| *z = (a - mean) / std);
            }
            let mut d = features.slice_mut(s![b, nv + v, .., .., ..]);
            for axis in 0..3 {
                let m = n as isize;
                for ((i, j, k), out) in d.indexed_iter_mut() {
                    let at = |o: isize| {
                        let mut ix = [i, j, k];
                        ix[axis] = (ix[axis] as isize + o).clamp(0, m - 1) as usize;
                        field[ix]
                    };
                    *out += at(-2) - 4.0 * at(-1) + 6.0 * at(0) - 4.0 * at(1) + at(2);
                }
            }
            let rms = (d.iter().map(|a| a * a).sum::<f64>() / len).sqrt();
            if rms > 0.0 {
                d.mapv_inplace(|a| a / rms);
            }
            units[[b, v, 0, 0, 0]] = rms;
        }
    }
    (features, units)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fourth_differences_of_polynomials_and_standardised_values() {
        // Box 0, variable 0: i⁴ + j³ (δ⁴ = 24 away from the faces, the cubic drops out);
        // variable 1: constant (no features, unit 0).
        let n = 9;
        let x = Array5::from_shape_fn((1, 2, n, n, n), |(_, v, i, j, _)| {
            if v == 0 {
                (i as f64).powi(4) + (j as f64).powi(3)
            } else {
                3.0
            }
        });
        let (f, u) = normalised(x.view(), 1);
        assert_eq!(f.shape(), [1, 4, n, n, n]);
        let d = f.slice(s![0, 2, .., .., ..]);
        let interior = d.slice(s![2..n - 2, 2..n - 2, 2..n - 2]);
        for &a in &interior {
            assert!((a * u[[0, 0, 0, 0, 0]] - 24.0).abs() < 1e-9, "{a}");
        }
        let z = f.slice(s![0, 0, .., .., ..]);
        let len = z.len() as f64;
        assert!((z.sum() / len).abs() < 1e-12);
        assert!((z.iter().map(|a| a * a).sum::<f64>() / len - 1.0).abs() < 1e-12);
        assert!((d.iter().map(|a| a * a).sum::<f64>() / len - 1.0).abs() < 1e-12);
        assert_eq!(u[[0, 1, 0, 0, 0]], 0.0);
        assert!(f.slice(s![0, 1, .., .., ..]).iter().all(|&a| a == 0.0));
        assert!(f.slice(s![0, 3, .., .., ..]).iter().all(|&a| a == 0.0));
    }

    #[test]
    fn phase_channels_have_period_factor_and_mean_zero() {
        let n = 8;
        let x = Array5::from_shape_fn((2, 1, n, n, n), |(b, _, i, j, k)| {
            (b + i + 2 * j + 3 * k) as f64
        });
        for (factor, harmonics) in [(2, 1), (4, 3)] {
            let (f, _) = normalised(x.view(), factor);
            assert_eq!(Inputs::Normalised.channels(1, factor), 2 + 3 * harmonics);
            assert_eq!(f.shape()[1], 2 + 3 * harmonics);
            for c in 2..f.shape()[1] {
                let ch = f.slice(s![.., c, .., .., ..]);
                assert!(
                    ch.sum().abs() < 1e-12,
                    "F = {factor}, channel {c}: mean zero"
                );
                assert!(
                    ch.iter().any(|&a| a.abs() > 0.5),
                    "F = {factor}, channel {c}: not zero"
                );
                // Constant along the two other axes, period F along its own.
                let axis = (c - 2) / harmonics;
                for ((_, i, j, k), &a) in ch.indexed_iter() {
                    let mut ix = [0; 3];
                    ix[axis] = [i, j, k][axis] % factor;
                    assert_eq!(a, ch[[0, ix[0], ix[1], ix[2]]]);
                }
            }
        }
        // At factor 2 the phase of axis x is (−1)^i.
        let (f, _) = normalised(x.view(), 2);
        assert_eq!(f[[1, 2, 3, 5, 6]], -1.0);
        assert_eq!(f[[1, 2, 4, 5, 6]], 1.0);
    }
}
