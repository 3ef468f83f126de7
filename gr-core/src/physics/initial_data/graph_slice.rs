//! A slice `t = g(x, y, z)` of Minkowski space: exact vacuum data with non-trivial `h`, `K`,
//! `A` and `Γ` (the shared data's section 2).

use std::f64::consts::PI;

use num_dual::Dual;

use super::{DualScalar, Spacetime};

/// A height function `g(x, y, z)`, written generically so that it can be differentiated
/// exactly (twice: once for the metric, once more for `K_ij`).
pub trait HeightFunction {
    /// `g` at `x`.
    fn height<D: DualScalar>(&self, x: [D; 3]) -> D;
}

/// The height function of the shared graph-slice data (`shared/data/README.md`, section 2):
///
/// `g = 0.05 sin(2π x + 0.3) sin(2π y + 0.7) sin(2π z + 1.1)
///      + 0.03 cos(2π (x + 2y − z)/1.5 + 0.4) + 0.02 x y`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct StandardGraphHeight;

impl HeightFunction for StandardGraphHeight {
    fn height<D: DualScalar>(&self, x: [D; 3]) -> D {
        let tp = 2.0 * PI;
        let s = (x[0] * tp + 0.3).sin() * (x[1] * tp + 0.7).sin() * (x[2] * tp + 1.1).sin();
        let c = ((x[0] + x[1] * 2.0 - x[2]) * (tp / 1.5) + 0.4).cos();
        s * 0.05 + c * 0.03 + x[0] * x[1] * 0.02
    }
}

/// Minkowski space in the coordinates `t' = t − g(x)`, whose `t' = 0` slice is the graph
/// `t = g(x)`:
///
/// `ds² = −(dt' + ∂_i g dx^i)² + δ_ij dx^i dx^j`, i.e. `g_00 = −1`, `g_0i = −∂_i g`,
/// `g_ij = δ_ij − ∂_i g ∂_j g`.
///
/// On the slice: `α = s^(-1/2)` with `s = 1 − |∇g|²` (the slice is spacelike where `s > 0`),
/// `β_i = −∂_i g`, `γ_ij = δ_ij − ∂_i g ∂_j g` and, with GRChombo's sign,
/// `K_ij = −∂_i∂_j g / √s`. With [`super::Gauge::UnitLapseZeroShift`] and
/// [`StandardGraphHeight`] the CCZ4 state is that of the files `graph_slice_{N}.dat`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct GraphSlice<G = StandardGraphHeight> {
    /// The height function `g`.
    pub height: G,
}

impl GraphSlice<StandardGraphHeight> {
    /// The slice of the shared graph-slice data.
    #[must_use]
    pub fn standard() -> Self {
        GraphSlice {
            height: StandardGraphHeight,
        }
    }
}

impl<G: HeightFunction> GraphSlice<G> {
    /// The slice `t = g(x)` of the height function `height`.
    pub fn new(height: G) -> Self {
        GraphSlice { height }
    }

    /// `∇g` at `x`, by one dual-number evaluation per direction.
    pub fn gradient<D: DualScalar>(&self, x: [D; 3]) -> [D; 3] {
        let zero = D::from(0.0);
        let mut grad = [zero; 3];
        for (i, gi) in grad.iter_mut().enumerate() {
            let mut p = [
                Dual::new(x[0], zero),
                Dual::new(x[1], zero),
                Dual::new(x[2], zero),
            ];
            p[i].eps = D::from(1.0);
            *gi = self.height.height(p).eps;
        }
        grad
    }
}

impl<G: HeightFunction> Spacetime for GraphSlice<G> {
    fn metric<D: DualScalar>(&self, x: [D; 4]) -> [[D; 4]; 4] {
        let v = self.gradient([x[1], x[2], x[3]]);
        let mut g = [[D::from(0.0); 4]; 4];
        g[0][0] = D::from(-1.0);
        for i in 0..3 {
            g[0][i + 1] = -v[i];
            g[i + 1][0] = -v[i];
            for j in 0..3 {
                let d = if i == j { 1.0 } else { 0.0 };
                g[i + 1][j + 1] = -(v[i] * v[j]) + d;
            }
        }
        g
    }
}
