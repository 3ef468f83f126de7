//! The maximum constraint violation of generated super-resolution data, on a coarse box and
//! on the box of twice the resolution at the same points: the two measurements of a
//! convergence order.

use gr_examples::sr::data::{generate, Region, Scenario};
use gr_examples::sr::physics::Physics;

/// `max |H|, max |M_i|` over the interior points of one box of `n³` points at spacing `dx`
/// of the data `scenario` generates for `gen`, scored by `score` (`fine`: the box of
/// `(2n − 1)³` points at `dx/2` with the same origin, at the same points: coarse interior
/// index `i` is fine index `2i + 2`).
pub fn max_constraints(
    scenario: &Scenario,
    gen: &Physics,
    score: &Physics,
    dx: f64,
    n: usize,
    fine: bool,
) -> [f64; 4] {
    let (h, size) = if fine { (dx / 2.0, 2 * n - 1) } else { (dx, n) };
    let region = Region {
        origin: [1.4, -0.3, 0.2],
        dx: h,
        box_size: size,
        boxes: [1, 1, 1],
    };
    let sample = generate(scenario, 0.4884, &region, None, gen).unwrap();
    assert_eq!(sample.coarse.vars.len(), gen.vars().len());
    let c = score.constraints(&sample.coarse, h).unwrap();
    let at = |i: usize| if fine { 2 * i + 2 } else { i };
    let mut m = [0.0f64; 4];
    for (k, mk) in m.iter_mut().enumerate() {
        for i in 0..n - 4 {
            for j in 0..n - 4 {
                for l in 0..n - 4 {
                    *mk = mk.max(c[[0, k, at(i), at(j), at(l)]].abs());
                }
            }
        }
    }
    m
}
