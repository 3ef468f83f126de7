//! Analytic initial data: the shared graph-slice file, closed forms of Schwarzschild and Kerr
//! in Kerr–Schild coordinates, Brill–Lindquist, the CCZ4 algebra, sampling onto boxes, and an
//! independent oracle: the ADM Hamiltonian and momentum constraints with exact (nested
//! dual-number) derivatives.

// Tensor expressions are written with explicit index loops, as in the equations.
#![allow(clippy::needless_range_loop)]

use std::path::{Path, PathBuf};

use gr_core::initial_data::{
    adm_from_metric, ccz4_from_adm, sample_boxes, AdmSlice, BoxLayout, BrillLindquist, DualScalar,
    Excision, GraphSlice, KerrSchild, LorentzBoost, Puncture,
};
use gr_core::{Ccz4Point, Gauge, GrError, InitialData, MetricInitialData, Spacetime, CCZ4_VARS};
use num_dual::{Dual64, DualNum};

// ---------------------------------------------------------------------------------------------
// helpers

/// A file of the shared data folder, `<workspace>/../shared/data`.
fn data_file(rel: &str) -> PathBuf {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data")
        .join(rel);
    assert!(p.is_file(), "test data {} not found", p.display());
    p
}

/// Raw GRTL reader: little-endian f64, x fastest then y then z, 25 variables per point.
/// Returns `v[box][x][y][z][var]` flattened by the closure below.
fn read_dat(path: &Path, n: usize) -> Vec<f64> {
    let bytes = std::fs::read(path).expect("read .dat");
    assert_eq!(bytes.len() % (8 * 25 * n * n * n), 0, "file size");
    bytes
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
        .collect()
}

fn dat_at(v: &[f64], n: usize, b: usize, x: usize, y: usize, z: usize, var: usize) -> f64 {
    v[((((b * n + z) * n + y) * n + x) * 25) + var]
}

fn inv3(m: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let det = det3(m);
    let c = |a: usize, b: usize, c: usize, d: usize| m[a][b] * m[c][d] - m[a][d] * m[c][b];
    [
        [
            c(1, 1, 2, 2) / det,
            -c(0, 1, 2, 2) / det,
            c(0, 1, 1, 2) / det,
        ],
        [
            -c(1, 0, 2, 2) / det,
            c(0, 0, 2, 2) / det,
            -c(0, 0, 1, 2) / det,
        ],
        [
            c(1, 0, 2, 1) / det,
            -c(0, 0, 2, 1) / det,
            c(0, 0, 1, 1) / det,
        ],
    ]
}

fn det3(m: &[[f64; 3]; 3]) -> f64 {
    m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
}

fn spinning_boosted_bh() -> KerrSchild {
    KerrSchild::builder(1.0)
        .spin(0.7)
        .velocity([0.3, -0.2, 0.1])
        .centre([0.5, 0.2, -0.3])
        .build()
        .expect("valid black hole")
}

fn bl_binary() -> BrillLindquist {
    BrillLindquist::binary(1.0, [-1.0, 0.0, 0.0], 0.5, [1.0, 0.0, 0.0]).expect("valid binary")
}

/// Points used for pointwise checks (none near the origin or the BL punctures).
fn sample_points() -> Vec<[f64; 3]> {
    vec![
        [2.0, 0.3, -0.4],
        [-1.3, 2.2, 0.9],
        [0.4, -0.7, 3.1],
        [-3.0, -2.5, 1.5],
        [5.5, 1.0, -2.0],
        [1.1, 1.2, 1.3],
        [0.2, -2.9, -0.6],
    ]
}

// ---------------------------------------------------------------------------------------------
// exact ADM constraints: an oracle independent of the CCZ4 algebra

/// `(H, M_i, scale)` with `H = R + K² − K_ij K^ij`, `M_i = D_j K^j_i − D_i K`, computed from
/// `γ_ij`, `∂γ`, `∂∂γ`, `K_ij`, `∂K` by nested dual numbers (the outer `Dual64` seeded along
/// each axis differentiates the ADM quantities, whose own first derivatives come from the
/// inner duals of `adm_from_metric`). `scale` = the largest of `|R_ij|`, `K²`, `K_ij K^ij`.
fn adm_constraints<S: Spacetime>(st: &S, x: [f64; 3]) -> (f64, [f64; 3], f64) {
    let mut gam = [[0.0; 3]; 3];
    let mut dgam = [[[0.0; 3]; 3]; 3];
    let mut ddgam = [[[[0.0; 3]; 3]; 3]; 3];
    let mut kk = [[0.0; 3]; 3];
    let mut dk = [[[0.0; 3]; 3]; 3];
    for l in 0..3 {
        let mut p = [
            Dual64::from_re(x[0]),
            Dual64::from_re(x[1]),
            Dual64::from_re(x[2]),
        ];
        p[l].eps = 1.0;
        let adm: AdmSlice<Dual64> = adm_from_metric(st, p).expect("adm");
        for i in 0..3 {
            for j in 0..3 {
                gam[i][j] = adm.gamma[i][j].re;
                kk[i][j] = adm.k[i][j].re;
                dk[i][j][l] = adm.k[i][j].eps;
                // the inner and outer derivative of γ agree
                let inner = adm.d_gamma[i][j][l].re;
                let outer = adm.gamma[i][j].eps;
                assert!((inner - outer).abs() <= 1e-13 * (1.0 + inner.abs()));
                for k in 0..3 {
                    dgam[i][j][k] = adm.d_gamma[i][j][k].re;
                    ddgam[i][j][k][l] = adm.d_gamma[i][j][k].eps;
                }
            }
        }
    }
    let gi = inv3(&gam);
    // Γ_lij and ∂_m Γ_lij
    let mut cl = [[[0.0; 3]; 3]; 3];
    let mut dcl = [[[[0.0; 3]; 3]; 3]; 3];
    for l in 0..3 {
        for i in 0..3 {
            for j in 0..3 {
                cl[l][i][j] = 0.5 * (dgam[j][l][i] + dgam[i][l][j] - dgam[i][j][l]);
                for m in 0..3 {
                    dcl[l][i][j][m] =
                        0.5 * (ddgam[j][l][i][m] + ddgam[i][l][j][m] - ddgam[i][j][l][m]);
                }
            }
        }
    }
    // ∂_m γ^kl = −γ^ka ∂_m γ_ab γ^bl
    let mut dgi = [[[0.0; 3]; 3]; 3];
    for k in 0..3 {
        for l in 0..3 {
            for m in 0..3 {
                let mut s = 0.0;
                for a in 0..3 {
                    for b in 0..3 {
                        s -= gi[k][a] * dgam[a][b][m] * gi[b][l];
                    }
                }
                dgi[k][l][m] = s;
            }
        }
    }
    let mut ch = [[[0.0; 3]; 3]; 3];
    let mut dch = [[[[0.0; 3]; 3]; 3]; 3];
    for k in 0..3 {
        for i in 0..3 {
            for j in 0..3 {
                for l in 0..3 {
                    ch[k][i][j] += gi[k][l] * cl[l][i][j];
                    for m in 0..3 {
                        dch[k][i][j][m] += dgi[k][l][m] * cl[l][i][j] + gi[k][l] * dcl[l][i][j][m];
                    }
                }
            }
        }
    }
    // R_ij = ∂_k Γ^k_ij − ∂_j Γ^k_ik + Γ^k_kl Γ^l_ij − Γ^k_jl Γ^l_ik
    let mut ricci = 0.0;
    let mut ricci_max = 0.0_f64;
    for i in 0..3 {
        for j in 0..3 {
            let mut r = 0.0;
            for k in 0..3 {
                r += dch[k][i][j][k] - dch[k][i][k][j];
                for l in 0..3 {
                    r += ch[k][k][l] * ch[l][i][j] - ch[k][j][l] * ch[l][i][k];
                }
            }
            ricci += gi[i][j] * r;
            ricci_max = ricci_max.max(r.abs());
        }
    }
    let mut trk = 0.0;
    let mut kk2 = 0.0;
    for i in 0..3 {
        for j in 0..3 {
            trk += gi[i][j] * kk[i][j];
            for a in 0..3 {
                for b in 0..3 {
                    kk2 += gi[i][a] * gi[j][b] * kk[i][j] * kk[a][b];
                }
            }
        }
    }
    let ham = ricci + trk * trk - kk2;
    // D_k K_ij
    let mut dkc = [[[0.0; 3]; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            for k in 0..3 {
                let mut s = dk[i][j][k];
                for l in 0..3 {
                    s -= ch[l][k][i] * kk[l][j] + ch[l][k][j] * kk[i][l];
                }
                dkc[i][j][k] = s;
            }
        }
    }
    let mut mom = [0.0; 3];
    for (i, m) in mom.iter_mut().enumerate() {
        for j in 0..3 {
            for k in 0..3 {
                *m += gi[j][k] * (dkc[i][j][k] - dkc[j][k][i]);
            }
        }
    }
    let scale = ricci_max.max(trk * trk).max(kk2.abs());
    (ham, mom, scale)
}

fn assert_vacuum<S: Spacetime>(name: &str, st: &S, points: &[[f64; 3]]) {
    let mut worst = (0.0_f64, 0.0_f64, 0.0_f64);
    for &x in points {
        let (h, m, scale) = adm_constraints(st, x);
        let mmax = m.iter().fold(0.0_f64, |a, b| a.max(b.abs()));
        assert!(
            h.abs() < 1e-10 && mmax < 1e-10,
            "{name} at {x:?}: H = {h:e}, M = {m:?} (scale {scale})"
        );
        assert!(
            scale > 1e-3,
            "{name} at {x:?}: the check is trivial (scale {scale})"
        );
        worst = (worst.0.max(h.abs()), worst.1.max(mmax), worst.2.max(scale));
    }
    println!(
        "{name}: max |H| = {:.2e}, max |M_i| = {:.2e} (largest |R_ij|, K^2, K_ij K^ij: {:.2})",
        worst.0, worst.1, worst.2
    );
}

// ---------------------------------------------------------------------------------------------
// 1. the shared graph-slice data

#[test]
fn graph_slice_reproduces_shared_file() {
    let n = 7;
    let file = read_dat(&data_file("graph_slice/graph_slice_7.dat"), n);
    let data = MetricInitialData::new(GraphSlice::standard(), Gauge::UnitLapseZeroShift);
    let layout = BoxLayout::single([0.1875, 0.5625, 0.625], 1.0 / 16.0, n);
    let s = sample_boxes(&data, &layout, &Excision::none()).expect("sample");
    assert_eq!(s.boxes.n_boxes(), 1);
    assert_eq!(s.origins, vec![[0.1875, 0.5625, 0.625]]);
    let mut worst = [0.0_f64; 25];
    for x in 0..n {
        for y in 0..n {
            for z in 0..n {
                for (v, w) in worst.iter_mut().enumerate() {
                    let ours = s.boxes.data[[0, v, x, y, z]];
                    let theirs = dat_at(&file, n, 0, x, y, z, v);
                    *w = w.max((ours - theirs).abs());
                }
            }
        }
    }
    for (v, w) in worst.iter().enumerate() {
        println!("{:>7}: max |ours - file| = {w:.2e}", CCZ4_VARS[v]);
        // chi, h, K, A, Theta, Gamma: exact data to rounding; gauge: identical.
        let tol = if v >= 18 { 0.0 } else { 1e-13 };
        assert!(*w <= tol, "{}: {w:e} > {tol:e}", CCZ4_VARS[v]);
    }
}

#[test]
fn graph_slice_closed_form_and_sign() {
    // K_ij = −∂_i∂_j g / √s with the GRChombo sign; lapse 1/√s, β_i = −∂_i g.
    let gs = GraphSlice::standard();
    for x in [[0.3, 0.7, 0.8], [0.1, -0.4, 0.25]] {
        let adm = adm_from_metric(&gs, x).expect("adm");
        let v = gs.gradient(x);
        let s = 1.0 - v.iter().map(|c| c * c).sum::<f64>();
        assert!((adm.lapse - 1.0 / s.sqrt()).abs() < 1e-14);
        for i in 0..3 {
            let beta_lo: f64 = (0..3).map(|j| adm.gamma[i][j] * adm.shift[j]).sum();
            assert!((beta_lo + v[i]).abs() < 1e-14);
            // ∂_i∂_j g by differentiating the exact gradient once more
            let mut p = [
                Dual64::from_re(x[0]),
                Dual64::from_re(x[1]),
                Dual64::from_re(x[2]),
            ];
            p[i].eps = 1.0;
            let dv = gs.gradient(p);
            for j in 0..3 {
                let want = -dv[j].eps / s.sqrt();
                assert!((adm.k[i][j] - want).abs() < 1e-13, "K_{i}{j}");
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// 2. Schwarzschild and Kerr in Kerr–Schild coordinates

#[test]
fn schwarzschild_kerr_schild_closed_forms() {
    let m = 1.3;
    // Kerr with a = 0 through the general Kerr code path must be Schwarzschild.
    for bh in [
        KerrSchild::schwarzschild(m).expect("bh"),
        KerrSchild::kerr(m, 0.0).expect("bh"),
    ] {
        for x in sample_points() {
            let r = (x[0] * x[0] + x[1] * x[1] + x[2] * x[2]).sqrt();
            let nv = [x[0] / r, x[1] / r, x[2] / r];
            let alpha = 1.0 / (1.0 + 2.0 * m / r).sqrt();
            let adm = adm_from_metric(&bh, x).expect("adm");
            assert!((adm.lapse - alpha).abs() < 1e-14, "lapse at {x:?}");
            let mut kmax = 0.0_f64;
            for i in 0..3 {
                let shift = 2.0 * m * x[i] / (r * r * (1.0 + 2.0 * m / r));
                assert!((adm.shift[i] - shift).abs() < 1e-14, "shift at {x:?}");
                for j in 0..3 {
                    let d = if i == j { 1.0 } else { 0.0 };
                    let gamma = d + 2.0 * m / r * nv[i] * nv[j];
                    assert!((adm.gamma[i][j] - gamma).abs() < 1e-14);
                    assert!(adm.dt_gamma[i][j].abs() == 0.0, "stationary");
                    // K_ij = 2Mα/r² [δ_ij − (2 + M/r) n_i n_j]
                    let kij = 2.0 * m * alpha / (r * r) * (d - (2.0 + m / r) * nv[i] * nv[j]);
                    kmax = kmax.max((adm.k[i][j] - kij).abs());
                }
            }
            assert!(kmax < 1e-14, "K_ij at {x:?}: {kmax:e}");
            // K = 2Mα³/r² (1 + 3M/r) > 0 (GRChombo sign). NB: not 2Mα/r² (1 + 3M/r).
            let p = ccz4_from_adm(&adm, Gauge::Metric);
            let k_closed = 2.0 * m * alpha.powi(3) / (r * r) * (1.0 + 3.0 * m / r);
            assert!(p.k > 0.0);
            assert!(
                (p.k - k_closed).abs() < 1e-14,
                "K at {x:?}: {} vs {k_closed}",
                p.k
            );
            let wrong = 2.0 * m * alpha / (r * r) * (1.0 + 3.0 * m / r);
            assert!((p.k - wrong).abs() > 1e-3);
            // χ = (1 + 2M/r)^(-1/3)
            assert!((p.chi - (1.0 + 2.0 * m / r).powf(-1.0 / 3.0)).abs() < 1e-15);
            assert!((p.lapse - alpha).abs() < 1e-14);
        }
    }
}

#[test]
fn kerr_closed_forms_and_spin_direction() {
    let (m, a) = (1.0, 0.6);
    let bh = KerrSchild::kerr(m, a).expect("bh");
    for x in sample_points() {
        // |l| = 1 on the slice, so det γ = 1 + 2H and α = (1 + 2H)^(-1/2).
        let r = bh.ks_radius(x[0], x[1], x[2]);
        let rho2 = x[0] * x[0] + x[1] * x[1] + x[2] * x[2];
        let lhs = r.powi(4) - (rho2 - a * a) * r * r - a * a * x[2] * x[2];
        assert!(lhs.abs() < 1e-12 * rho2 * rho2, "r equation");
        let hh = m * r.powi(3) / (r.powi(4) + a * a * x[2] * x[2]);
        let adm = adm_from_metric(&bh, x).expect("adm");
        assert!((adm.lapse - 1.0 / (1.0 + 2.0 * hh).sqrt()).abs() < 1e-14);
        let p = ccz4_from_adm(&adm, Gauge::Metric);
        assert!((p.chi - (1.0 + 2.0 * hh).powf(-1.0 / 3.0)).abs() < 1e-14);
    }
    // On the z axis r = |z|, so H = M z / (z² + a²).
    let z = 3.0_f64;
    let adm: AdmSlice<f64> = adm_from_metric(&bh, [0.0, 0.0, z]).expect("adm");
    let hz = m * z / (z * z + a * a);
    assert!((adm.lapse - 1.0 / (1.0 + 2.0 * hz).sqrt()).abs() < 1e-14);
    // Frame dragging: at (x > 0, 0, 0) the normal observers (dx/dt = −β) move towards +y for
    // a > 0 (angular momentum along +z) and towards −y for a < 0.
    for (spin, sign) in [(0.6, 1.0), (-0.6, -1.0)] {
        let bh = KerrSchild::kerr(1.0, spin).expect("bh");
        let adm: AdmSlice<f64> = adm_from_metric(&bh, [4.0, 0.0, 0.0]).expect("adm");
        assert!(
            sign * -adm.shift[1] > 1e-3,
            "frame dragging {spin}: {:?}",
            adm.shift
        );
        assert!(adm.shift[2].abs() < 1e-15);
    }
}

#[test]
fn boost_with_zero_velocity_equals_unboosted() {
    let c = [0.25, -0.5, 0.75];
    let moved = KerrSchild::builder(1.0)
        .spin(0.5)
        .velocity([0.0, 0.0, 0.0])
        .centre(c)
        .build()
        .expect("bh");
    let at_origin = KerrSchild::kerr(1.0, 0.5).expect("bh");
    for x in sample_points() {
        let xs = [x[0] + c[0], x[1] + c[1], x[2] + c[2]];
        let p = MetricInitialData::new(moved, Gauge::Metric)
            .ccz4_at(xs)
            .expect("ccz4");
        let q = MetricInitialData::new(at_origin, Gauge::Metric)
            .ccz4_at(x)
            .expect("ccz4");
        let (pa, qa) = (p.to_array(), q.to_array());
        for v in 0..25 {
            assert!(
                (pa[v] - qa[v]).abs() <= 1e-15 * (1.0 + qa[v].abs()),
                "{}: {} vs {}",
                CCZ4_VARS[v],
                pa[v],
                qa[v]
            );
        }
    }
    // A tiny velocity goes through the full boost matrices and must be close to v = 0.
    let slow = KerrSchild::builder(1.0)
        .spin(0.5)
        .velocity([1e-9, -2e-9, 1e-9])
        .build()
        .expect("bh");
    for x in sample_points() {
        let p = MetricInitialData::new(slow, Gauge::Metric)
            .ccz4_at(x)
            .expect("ccz4");
        let q = MetricInitialData::new(at_origin, Gauge::Metric)
            .ccz4_at(x)
            .expect("ccz4");
        let d = p
            .to_array()
            .iter()
            .zip(q.to_array())
            .fold(0.0_f64, |m, (a, b)| m.max((a - b).abs()));
        assert!(d < 1e-7, "v ~ 1e-9 differs from v = 0 by {d}");
    }
}

#[test]
fn lorentz_boost_preserves_minkowski_and_moves_the_hole() {
    let v = [0.3, -0.2, 0.5];
    let b = LorentzBoost::new(v, [1.0, 2.0, 3.0]).expect("boost");
    let eta = [
        [-1.0, 0.0, 0.0, 0.0],
        [0.0, 1.0, 0.0, 0.0],
        [0.0, 0.0, 1.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ];
    let g: [[f64; 4]; 4] = b.metric_to_lab(eta);
    for m in 0..4 {
        for n in 0..4 {
            assert!((g[m][n] - eta[m][n]).abs() < 1e-15, "Λᵀ η Λ = η");
        }
    }
    // the rest-frame origin is at c + v t
    for t in [0.0, 1.5, -2.0] {
        let x = [t, 1.0 + v[0] * t, 2.0 + v[1] * t, 3.0 + v[2] * t];
        let xr = b.to_rest(x);
        for c in &xr[1..] {
            assert!(c.abs() < 1e-14);
        }
    }
    // a boosted hole carries momentum: K_ij is not that of the hole at rest
    let bh = spinning_boosted_bh();
    let rest = KerrSchild::builder(1.0)
        .spin(0.7)
        .centre([0.5, 0.2, -0.3])
        .build()
        .expect("bh");
    let x = [3.0_f64, 1.0, -1.0];
    let kb = adm_from_metric(&bh, x).expect("adm").k;
    let kr = adm_from_metric(&rest, x).expect("adm").k;
    assert!((kb[0][1] - kr[0][1]).abs() > 1e-3);
}

#[test]
fn invalid_black_hole_parameters_are_errors() {
    assert!(matches!(
        KerrSchild::schwarzschild(0.0),
        Err(GrError::InvalidParameter { .. })
    ));
    assert!(KerrSchild::schwarzschild(f64::NAN).is_err());
    assert!(KerrSchild::kerr(1.0, 1.5).is_err());
    assert!(KerrSchild::builder(1.0)
        .velocity([0.6, 0.8, 0.0])
        .build()
        .is_err());
    assert!(KerrSchild::builder(1.0)
        .centre([f64::INFINITY, 0.0, 0.0])
        .build()
        .is_err());
    assert!(BrillLindquist::new(vec![]).is_err());
    assert!(BrillLindquist::binary(1.0, [0.0; 3], -1.0, [1.0, 0.0, 0.0]).is_err());
    assert!(BrillLindquist::binary(1.0, [0.0; 3], 1.0, [0.0; 3]).is_err());
    // a metric whose t = 0 slice is timelike is reported, not a panic
    struct Timelike;
    impl Spacetime for Timelike {
        fn metric<D: DualScalar>(&self, _x: [D; 4]) -> [[D; 4]; 4] {
            let z = D::from(0.0);
            let o = D::from(1.0);
            [[o, z, z, z], [z, o, z, z], [z, z, o, z], [z, z, z, o]]
        }
    }
    let e = adm_from_metric(&Timelike, [1.0, 2.0, 3.0]).expect_err("not spacelike");
    assert!(e.to_string().contains("not spacelike"), "{e}");
}

// ---------------------------------------------------------------------------------------------
// 3. Brill–Lindquist

#[test]
fn brill_lindquist_known_point_and_general_path() {
    let bl = bl_binary();
    // at the origin ψ = 1 + 1/2 + 0.5/2 = 1.75
    let p = bl.ccz4_at([0.0, 0.0, 0.0]).expect("ccz4");
    assert_eq!(p.chi, 1.75_f64.powi(-4));
    assert!((p.lapse - 1.75_f64.powi(-2)).abs() < 1e-16);
    assert_eq!(p.h, [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]);
    assert_eq!(
        (p.k, p.a, p.gamma, p.shift),
        (0.0, [[0.0; 3]; 3], [0.0; 3], [0.0; 3])
    );
    // at (0, 1, 0): distances √2 to both punctures
    let q = bl.ccz4_at([0.0, 1.0, 0.0]).expect("ccz4");
    let psi = 1.0 + 1.5 / (2.0 * 2.0_f64.sqrt());
    assert!((q.chi - psi.powi(-4)).abs() < 1e-16);
    // the general path through the carrier metric agrees with the closed form
    let gen = MetricInitialData::new(bl.clone(), Gauge::Metric);
    for x in sample_points() {
        let a = bl.ccz4_at(x).expect("closed").to_array();
        let b = gen.ccz4_at(x).expect("general").to_array();
        for v in 0..25 {
            assert!(
                (a[v] - b[v]).abs() < 2e-15,
                "{}: {} vs {}",
                CCZ4_VARS[v],
                a[v],
                b[v]
            );
        }
    }
    let unit = bl.clone().with_gauge(Gauge::UnitLapseZeroShift);
    assert_eq!(unit.ccz4_at([0.0, 0.0, 0.0]).expect("ccz4").lapse, 1.0);
}

// ---------------------------------------------------------------------------------------------
// 4. CCZ4 algebra: det h = 1, trace-free A, Γ^i = h^jk Γ̃^i_jk, reconstruction of γ and K_ij

fn check_ccz4_algebra<S: Spacetime>(name: &str, st: &S, x: [f64; 3]) {
    let adm = adm_from_metric(st, x).expect("adm");
    let p = ccz4_from_adm(&adm, Gauge::Metric);
    assert!(
        (det3(&p.h) - 1.0).abs() < 1e-14,
        "{name}: det h - 1 = {:e}",
        det3(&p.h) - 1.0
    );
    let hi = inv3(&p.h);
    let mut tr_a = 0.0;
    let mut amax = 0.0_f64;
    for i in 0..3 {
        for j in 0..3 {
            tr_a += hi[i][j] * p.a[i][j];
            amax = amax.max(p.a[i][j].abs());
            assert_eq!(p.h[i][j], p.h[j][i]);
            assert_eq!(p.a[i][j], p.a[j][i]);
            // γ = h/χ and K_ij = A_ij/χ + γ_ij K/3
            assert!(
                (p.h[i][j] / p.chi - adm.gamma[i][j]).abs() < 1e-14 * (1.0 + adm.gamma[i][j].abs())
            );
            let kij = p.a[i][j] / p.chi + adm.gamma[i][j] * p.k / 3.0;
            assert!(
                (kij - adm.k[i][j]).abs() < 1e-14 * (1.0 + adm.k[i][j].abs()),
                "{name}: K_ij"
            );
        }
    }
    assert!(
        tr_a.abs() < 1e-14 * (1.0 + amax),
        "{name}: h^ij A_ij = {tr_a:e}"
    );
    // Γ^i against h^jk Γ̃^i_jk from the exact derivative of h_ij = det(γ)^(-1/3) γ_ij
    let mut dh = [[[0.0; 3]; 3]; 3];
    for k in 0..3 {
        let mut q = [
            Dual64::from_re(x[0]),
            Dual64::from_re(x[1]),
            Dual64::from_re(x[2]),
        ];
        q[k].eps = 1.0;
        let a: AdmSlice<Dual64> = adm_from_metric(st, q).expect("adm");
        let g = a.gamma;
        let det = g[0][0] * (g[1][1] * g[2][2] - g[1][2] * g[2][1])
            - g[0][1] * (g[1][0] * g[2][2] - g[1][2] * g[2][0])
            + g[0][2] * (g[1][0] * g[2][1] - g[1][1] * g[2][0]);
        let chi = det.powf(-1.0 / 3.0);
        for i in 0..3 {
            for j in 0..3 {
                dh[i][j][k] = (g[i][j] * chi).eps;
            }
        }
    }
    for i in 0..3 {
        let mut gt = 0.0;
        for j in 0..3 {
            for k in 0..3 {
                for l in 0..3 {
                    let chris_ljk = 0.5 * (dh[j][l][k] + dh[k][l][j] - dh[j][k][l]);
                    gt += hi[j][k] * hi[i][l] * chris_ljk;
                }
            }
        }
        assert!(
            (gt - p.gamma[i]).abs() < 1e-13 * (1.0 + gt.abs()),
            "{name}: Gamma^{i} = {} vs h^jk Chris^i_jk = {gt}",
            p.gamma[i]
        );
    }
}

#[test]
fn ccz4_algebra_is_consistent() {
    let bh = spinning_boosted_bh();
    let gs = GraphSlice::standard();
    let bl = bl_binary();
    for x in sample_points() {
        check_ccz4_algebra("boosted Kerr", &bh, x);
        check_ccz4_algebra("graph slice", &gs, [x[0] * 0.1, x[1] * 0.1, x[2] * 0.1]);
        check_ccz4_algebra("Brill-Lindquist", &bl, x);
    }
}

// ---------------------------------------------------------------------------------------------
// 5. exact vacuum: H = M_i = 0

#[test]
fn kerr_schild_states_satisfy_the_constraints_exactly() {
    let mut pts = sample_points();
    // inside the horizon (r+ ≈ 1.71 for a = 0.7) but away from the ring
    pts.push([0.4, 0.3, 1.0]);
    pts.push([-0.2, 0.9, -0.5]);
    assert_vacuum(
        "Schwarzschild",
        &KerrSchild::schwarzschild(1.0).expect("bh"),
        &pts,
    );
    assert_vacuum(
        "Kerr a = 0.9",
        &KerrSchild::kerr(1.0, 0.9).expect("bh"),
        &pts,
    );
    assert_vacuum(
        "boosted Schwarzschild",
        &KerrSchild::builder(1.0)
            .velocity([0.0, 0.0, 0.6])
            .build()
            .expect("bh"),
        &pts,
    );
    let bh = spinning_boosted_bh();
    let shifted: Vec<[f64; 3]> = pts
        .iter()
        .map(|x| [x[0] + 0.5, x[1] + 0.2, x[2] - 0.3])
        .collect();
    assert_vacuum("boosted spinning Kerr", &bh, &shifted);
}

#[test]
fn brill_lindquist_and_graph_slice_satisfy_the_constraints_exactly() {
    let mut pts = sample_points();
    pts.push([-1.0, 0.1, 0.05]);
    pts.push([0.9, -0.1, 0.1]);
    assert_vacuum("Brill-Lindquist", &bl_binary(), &pts);
    let three = BrillLindquist::new(vec![
        Puncture {
            mass: 0.3,
            position: [0.0, 1.0, 0.0],
        },
        Puncture {
            mass: 0.6,
            position: [1.0, -1.0, 0.5],
        },
        Puncture {
            mass: 0.2,
            position: [-1.0, 0.0, -0.5],
        },
    ])
    .expect("bl");
    assert_vacuum("Brill-Lindquist, 3 punctures", &three, &pts);
    let small: Vec<[f64; 3]> = pts
        .iter()
        .map(|x| [x[0] * 0.1, x[1] * 0.1, x[2] * 0.1])
        .collect();
    assert_vacuum("graph slice", &GraphSlice::standard(), &small);
}

#[test]
fn constraint_oracle_detects_non_vacuum_data() {
    // Schwarzschild with a position-dependent "mass": not a vacuum solution.
    struct Lumpy(KerrSchild);
    impl Spacetime for Lumpy {
        fn metric<D: DualScalar>(&self, x: [D; 4]) -> [[D; 4]; 4] {
            let mut g = self.0.metric(x);
            let f = x[1] * 0.1 + 1.0;
            for (m, row) in g.iter_mut().enumerate() {
                for (n, v) in row.iter_mut().enumerate() {
                    let eta = if m != n {
                        0.0
                    } else if m == 0 {
                        -1.0
                    } else {
                        1.0
                    };
                    *v = (*v - eta) * f + eta;
                }
            }
            g
        }
    }
    let (h, m, _) = adm_constraints(
        &Lumpy(KerrSchild::schwarzschild(1.0).expect("bh")),
        [3.0, 1.0, 0.5],
    );
    assert!(
        h.abs() > 1e-4 || m.iter().any(|c| c.abs() > 1e-4),
        "H = {h}, M = {m:?}"
    );
}

// ---------------------------------------------------------------------------------------------
// 6. sampling onto boxes

#[test]
fn sampling_tiles_boxes_and_matches_pointwise_values() {
    let data = MetricInitialData::new(spinning_boosted_bh(), Gauge::Metric);
    let (n, ghost, dx) = (8, 2, 0.25);
    let origin = [3.0, -1.0, 0.5];
    let layout = BoxLayout::tiled(origin, dx, n, ghost, [2, 1, 3]).expect("layout");
    assert_eq!(layout.step, 4);
    let s = sample_boxes(&data, &layout, &Excision::error(0.5)).expect("sample");
    assert_eq!(s.boxes.data.shape(), &[6, 25, 8, 8, 8]);
    assert_eq!(s.boxes.vars, CCZ4_VARS.map(String::from).to_vec());
    assert_eq!(s.origins[0], origin);
    // box (bx, by, bz) = (1, 0, 2) is number 1*3 + 2 = 5
    assert_eq!(s.origins[5], [origin[0] + 1.0, origin[1], origin[2] + 2.0]);
    for (b, o) in s.origins.iter().enumerate() {
        for (i, j, k) in [(0, 0, 0), (2, 3, 4), (7, 7, 7)] {
            let x = [
                o[0] + dx * i as f64,
                o[1] + dx * j as f64,
                o[2] + dx * k as f64,
            ];
            let want = data.ccz4_at(x).expect("ccz4").to_array();
            for (v, w) in want.iter().enumerate() {
                assert_eq!(s.boxes.data[[b, v, i, j, k]], *w);
            }
        }
    }
    // neighbouring interiors meet: the last interior point of box 0 along z (index 5) and the
    // first of box 1 (index 2) are one dx apart
    assert_eq!(
        s.origins[1][2] + 2.0 * dx - (s.origins[0][2] + 5.0 * dx),
        dx
    );
    // Ccz4Point round trip
    let p = Ccz4Point::from_array(&data.ccz4_at([3.0, 1.0, 2.0]).expect("ccz4").to_array());
    assert_eq!(p, data.ccz4_at([3.0, 1.0, 2.0]).expect("ccz4"));
}

#[test]
fn excision_is_an_error_unless_clamped() {
    let layout = BoxLayout::single([-1.0, -1.0, -1.0], 0.25, 9); // contains the origin
    let bh = MetricInitialData::new(KerrSchild::kerr(1.0, 0.5).expect("bh"), Gauge::Metric);
    let e = sample_boxes(&bh, &layout, &Excision::error(0.3)).expect_err("excised");
    let msg = e.to_string();
    assert!(matches!(e, GrError::InvalidParameter { .. }), "{msg}");
    assert!(
        msg.contains("excision") && msg.contains("box 0") && msg.contains("index ("),
        "{msg}"
    );
    // without an excision radius the singular point (r = 0 at the origin) still fails cleanly
    assert!(sample_boxes(&bh, &layout, &Excision::none()).is_err());
    // clamped: finite everywhere, and unchanged outside the radius
    let s = sample_boxes(&bh, &layout, &Excision::clamp(0.3)).expect("clamped");
    assert!(s.boxes.data.iter().all(|v| v.is_finite()));
    let x = [-1.0, -1.0, -1.0];
    assert_eq!(
        s.boxes.data[[0, 0, 0, 0, 0]],
        bh.ccz4_at(x).expect("ccz4").chi
    );
    // Brill–Lindquist with a puncture on a grid point
    let bl = BrillLindquist::binary(1.0, [0.0; 3], 1.0, [3.0, 0.0, 0.0]).expect("bl");
    assert!(sample_boxes(&bl, &layout, &Excision::error(0.1)).is_err());
    let s = sample_boxes(&bl, &layout, &Excision::clamp(0.1)).expect("clamped");
    let psi_clamped: f64 = 1.0 + 1.0 / 0.2 + 1.0 / 6.0;
    assert!((s.boxes.data[[0, 0, 4, 4, 4]] - psi_clamped.powi(-4)).abs() < 1e-15);
    // bad layouts
    assert!(BoxLayout::tiled([0.0; 3], 0.1, 4, 2, [1, 1, 1]).is_err());
    let mut bad = BoxLayout::single([0.0; 3], 0.1, 4);
    bad.dx = -1.0;
    assert!(sample_boxes(&bl, &bad, &Excision::none()).is_err());
    bad = BoxLayout::single([0.0; 3], 0.1, usize::MAX / 2);
    assert!(sample_boxes(&bl, &bad, &Excision::none()).is_err());
    assert!(sample_boxes(&bl, &layout, &Excision::error(f64::NAN)).is_err());
}
