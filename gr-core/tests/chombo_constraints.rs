//! GRChombo's own constraint values: `ConstraintsGRChombo.hdf5` (shared/data/grteclyn/
//! chombo_hdf5, read with the Chombo HDF5 reader) holds GRChombo's Ham and Mom1..3 of the
//! analytic test state `random_ccz4_initial_data` (GRTeclyn `Tests/Common/InitialData.hpp`)
//! on 16³ cells with cell (i, j, k) at (i, j, k)·dx, dx = 1/15. The state is built here from
//! the same polynomials and our constraints must reproduce the file to 1e-10, the tolerance of
//! GRTeclyn's own test (`h5diff -d 1e-10`). The state's metric is not positive definite in
//! part of the ghost layers, so the kernel runs unchecked, as GRChombo computes it anyway.

use std::path::Path;

use gr_core::ccz4::{self, Ricci};
use gr_core::{chombo, Boxes, CCZ4_VARS};
use ndarray::Array5;

const FILE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/data/grteclyn/chombo_hdf5/ConstraintsGRChombo.hdf5"
);

/// One polynomial of the test state: `c[0] + c[1] x + c[2] x² + c[3] x y³ + c[4] y z +
/// c[5] z² + c[6] z⁴` (the form of every component in `InitialData.hpp`).
fn poly(c: [f64; 7], [x, y, z]: [f64; 3]) -> f64 {
    c[0] + c[1] * x
        + c[2] * x * x
        + c[3] * x * y * y * y
        + c[4] * y * z
        + c[5] * z * z
        + c[6] * z * z * z * z
}

/// The physical metric g_ij: 11, 12, 13, 22, 23, 33.
const G: [[f64; 7]; 6] = [
    [
        1.36778, 2.39731, 4.53541, 19.9771, 6.13801, 5.65185, 9.35842,
    ],
    [
        -0.07646, -0.48786, -0.75098, -1.73683, 1.71676, 1.03662, 0.35630,
    ],
    [
        -0.10083, 0.12445, -1.26649, -1.95052, 0.73091, -1.49835, -2.39024,
    ],
    [
        0.84072, 2.31163, 3.32275, 15.1662, 8.48730, 3.05098, 17.8448,
    ],
    [
        -0.42495, -0.33464, -0.47012, -7.38477, 0.41896, -1.36394, 5.25894,
    ],
    [
        0.60995, 1.30428, 3.86237, 22.7614, 6.93818, 4.39250, 19.0244,
    ],
];

/// The extrinsic curvature K_ij: 11, 12, 13, 22, 23, 33.
const KIJ: [[f64; 7]; 6] = [
    [
        -0.16238, -0.74295, 0.51595, -6.60239, -0.76401, -1.81131, -3.88228,
    ],
    [
        0.15054, -0.60088, -0.15428, 3.16779, -2.00687, -1.35442, -0.67601,
    ],
    [
        -0.02174, -0.36243, 0.81531, 4.34918, 0.90419, -0.85088, -6.45097,
    ],
    [
        -0.47653, -0.43889, 0.87342, 4.24684, 0.26290, 1.90095, 3.69515,
    ],
    [
        0.37472, 0.03657, -0.10327, -0.95744, -1.20800, -0.43064, -0.25419,
    ],
    [
        0.34184, 0.21495, -0.73195, 7.81626, 2.48359, 1.89657, -4.10980,
    ],
];

/// Theta, Gamma1..3, lapse, shift1..3, B1..3, in the order of `CCZ4_VARS` after A33.
const REST: [[f64; 7]; 11] = [
    [
        0.27579, 0.25791, 1.40488, 5.68276, 3.04325, 1.81250, 1.01832,
    ],
    [
        -0.49482, 0.89227, 0.05571, -5.38570, 0.13979, -0.68588, -4.39964,
    ],
    [
        -0.09082, -0.31017, 1.06980, 7.81524, -1.65016, -0.53352, -3.20997,
    ],
    [
        -0.42367, 0.03891, -0.87898, 6.67657, -3.44662, -0.19655, 2.97524,
    ],
    [
        0.73578, 0.36898, 0.64348, 9.33487, 0.99469, 0.20515, 8.88385,
    ],
    [
        0.00000, 0.18795, -0.52389, -4.14079, 0.73135, -0.27057, 3.24187,
    ],
    [
        0.00000, -0.30316, -0.15184, -0.48815, 2.45991, -0.79248, 7.14007,
    ],
    [
        0.00000, 0.68835, -0.52219, -7.50449, -2.35372, -0.21476, 4.36363,
    ],
    [
        -0.26928, 0.35045, -0.48884, 2.72465, -2.59022, -0.27384, 0.38748,
    ],
    [
        0.40234, 0.26741, 1.94822, -0.78276, 2.12346, 0.69086, -4.47639,
    ],
    [
        0.40313, 0.00569, -1.12452, -5.49255, -2.21932, 0.49523, 1.29460,
    ],
];

/// The 25 CCZ4 variables of the test state at `p` (conformal decomposition as in
/// `InitialData.hpp`: χ = |det g|^(−1/3), h_ij = χ g_ij, K = g^ij K_ij,
/// A_ij = χ (K_ij − K g_ij / 3)).
fn state(p: [f64; 3]) -> [f64; 25] {
    let g: Vec<f64> = G.iter().map(|c| poly(*c, p)).collect();
    let k: Vec<f64> = KIJ.iter().map(|c| poly(*c, p)).collect();
    let (g11, g12, g13, g22, g23, g33) = (g[0], g[1], g[2], g[3], g[4], g[5]);
    let det = g11 * g22 * g33 + 2.0 * g12 * g13 * g23
        - g11 * g23 * g23
        - g22 * g13 * g13
        - g33 * g12 * g12;
    let inv = [
        (g22 * g33 - g23 * g23) / det,
        (g13 * g23 - g12 * g33) / det,
        (g12 * g23 - g13 * g22) / det,
        (g11 * g33 - g13 * g13) / det,
        (g12 * g13 - g11 * g23) / det,
        (g11 * g22 - g12 * g12) / det,
    ];
    let chi = det.abs().powf(-1.0 / 3.0);
    // Off-diagonal entries count twice in g^ij K_ij.
    let mult = [1.0, 2.0, 2.0, 1.0, 2.0, 1.0];
    let tr_k: f64 = (0..6).map(|a| mult[a] * inv[a] * k[a]).sum();
    let mut out = [0.0; 25];
    out[0] = chi;
    for a in 0..6 {
        out[1 + a] = chi * g[a];
        out[8 + a] = chi * (k[a] - tr_k * g[a] / 3.0);
    }
    out[7] = tr_k;
    for (i, c) in REST.iter().enumerate() {
        out[14 + i] = poly(*c, p);
    }
    out
}

#[test]
fn constraints_reproduce_grchombo_on_its_test_state() {
    let (h, _) = chombo::read(Path::new(FILE)).unwrap();
    assert_eq!(h.vars, ["Ham", "Mom1", "Mom2", "Mom3"]);
    let level = &h.levels[0];
    let patch = &level.patches[0];
    let dx = level.dx;
    let [nx, ny, nz] = patch.bx.shape();
    assert_eq!([nx, ny, nz], [16; 3]);
    // One box of the 16³ cells and 2 ghost points per face, point p at (lo + p − 2)·dx.
    let g = 2_usize;
    let n = nx + 2 * g;
    let lo = patch.bx.lo;
    let mut data = Array5::zeros((1, 25, n, n, n));
    for i in 0..n {
        for j in 0..n {
            for k in 0..n {
                let pos = [i, j, k].map(|q| q as f64 - g as f64);
                let pos = [0, 1, 2].map(|d| (lo[d] as f64 + pos[d]) * dx);
                for (v, val) in state(pos).into_iter().enumerate() {
                    data[(0, v, i, j, k)] = val;
                }
            }
        }
    }
    let boxes = Boxes::new(data, CCZ4_VARS.iter().map(|s| s.to_string()).collect()).unwrap();
    // The state is not physical everywhere: the checked call refuses it.
    let call = ccz4::kernel(Ricci::Metric)
        .call()
        .param("Lambda", 0.0)
        .unwrap();
    assert!(call.forward(&boxes, dx).is_err());
    let ours = call.unchecked().forward(&boxes, dx).unwrap();
    let mut worst = [0.0_f64; 4];
    let mut max_h = 0.0_f64;
    for ((c, i, j, k), theirs) in patch.data.indexed_iter() {
        let mine = ours[(0, c, i, j, k)];
        worst[c] = worst[c].max((mine - theirs).abs());
        if c == 0 {
            max_h = max_h.max(theirs.abs());
        }
    }
    eprintln!("max |ours - GRChombo| of Ham, Mom1..3: {worst:?}; max |Ham| = {max_h:.1}");
    assert!(max_h > 1000.0, "the file's Ham is large: {max_h}");
    for (c, w) in worst.iter().enumerate() {
        assert!(*w <= 1e-10, "component {c}: {w:e}");
    }
}
