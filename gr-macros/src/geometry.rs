//! Built-ins of the conformal decomposition, expanded directly into the DAG as GRChombo
//! computes them (`TensorAlgebra::compute_christoffel`, `CCZ4Geometry::compute_ricci_Z` with
//! Z = 0, `compute_d1_chris_contracted`). Index convention of the tables: row-major over the
//! index values in the order the symbol is written, e.g. `chris_kij` at `[k][i][j]`.

use crate::ast::Pos;
use crate::dag::{Dag, N};

/// A tensor whose components are DAG nodes (intermediates and built-ins).
#[derive(Clone)]
pub struct Table {
    /// Declared positions.
    pub pos: Vec<Pos>,
    /// Components, row-major over the index values.
    pub comps: Vec<N>,
}

impl Table {
    /// Component at index values `vals`.
    pub fn at(&self, vals: &[u8]) -> N {
        self.comps[vals.iter().fold(0usize, |acc, &v| acc * 3 + v as usize)]
    }
}

/// Where the Γ^i of a Ricci tensor comes from.
#[derive(Clone, Copy, PartialEq, Eq, Hash, Debug)]
pub enum GammaSource {
    /// An evolved vector field (the index of the field) and its finite-difference
    /// derivative.
    Field(usize),
    /// Computed from the metric and its derivatives.
    Metric,
}

/// What the built-ins read: the DAG they are built in, and the nodes of the conformal
/// metric h_ij, its inverse, the conformal factor χ and the evolved vector fields, with
/// their derivatives (the expander provides them).
pub trait Conformal {
    /// The DAG.
    fn dag(&mut self) -> &mut Dag;
    /// h_ij.
    fn h(&mut self, i: u8, j: u8) -> N;
    /// ∂_k h_ij.
    fn dh(&mut self, i: u8, j: u8, k: u8) -> N;
    /// ∂_k ∂_l h_ij.
    fn ddh(&mut self, i: u8, j: u8, k: u8, l: u8) -> N;
    /// h^ab.
    fn ginv(&mut self, a: u8, b: u8) -> N;
    /// χ.
    fn chi(&mut self) -> N;
    /// ∂_axes χ (one or two axes).
    fn d_chi(&mut self, axes: &[u8]) -> N;
    /// Component `k` of the vector field `field`.
    fn vector(&mut self, field: usize, k: u8) -> N;
    /// ∂_j of component `k` of the vector field `field`.
    fn d_vector(&mut self, field: usize, k: u8, j: u8) -> N;
}

const R3: [u8; 3] = [0, 1, 2];

/// Christoffel symbols of the first kind, Γ_kij = ½(∂_i h_jk + ∂_j h_ik − ∂_k h_ij).
pub fn chris_lll(e: &mut impl Conformal) -> Table {
    let mut comps = Vec::with_capacity(27);
    for k in R3 {
        for i in R3 {
            for j in R3 {
                let a = e.dh(j, k, i);
                let b = e.dh(i, k, j);
                let c = e.dh(i, j, k);
                let s = e.dag().add(a, b);
                let s = e.dag().sub(s, c);
                let half = e.dag().c(0.5);
                comps.push(e.dag().mul(half, s));
            }
        }
    }
    Table {
        pos: vec![Pos::Lo; 3],
        comps,
    }
}

/// Christoffel symbols of the second kind, Γ^k_ij = h^kl Γ_lij.
pub fn chris_ull(e: &mut impl Conformal) -> Table {
    let lll = chris_lll(e);
    let mut comps = Vec::with_capacity(27);
    for k in R3 {
        for i in R3 {
            for j in R3 {
                let terms: Vec<N> = R3
                    .iter()
                    .map(|&l| {
                        let g = e.ginv(k, l);
                        e.dag().mul(g, lll.at(&[l, i, j]))
                    })
                    .collect();
                comps.push(e.dag().sum(&terms));
            }
        }
    }
    Table {
        pos: vec![Pos::Up, Pos::Lo, Pos::Lo],
        comps,
    }
}

/// The contracted Christoffel symbols Γ^k = h^ij Γ^k_ij, computed from the metric.
pub fn chris_contracted(e: &mut impl Conformal) -> Table {
    let ull = chris_ull(e);
    let mut comps = Vec::with_capacity(3);
    for k in R3 {
        let mut terms = Vec::new();
        for i in R3 {
            for j in R3 {
                let g = e.ginv(i, j);
                terms.push(e.dag().mul(g, ull.at(&[k, i, j])));
            }
        }
        comps.push(e.dag().sum(&terms));
    }
    Table {
        pos: vec![Pos::Up],
        comps,
    }
}

/// ∂_j Γ^i computed from the metric (GRChombo `compute_d1_chris_contracted`), at `[i][j]`:
/// h^im h^np (∂_j∂_p h_mn − h^qr (∂_j h_nq ∂_r h_mp + ∂_j h_mn ∂_r h_pq)).
///
/// Evaluated in factored form (the same sums, regrouped): with E^q_mp = h^qr ∂_r h_mp and
/// F_p = E^q_pq, the bracket is ∂_j∂_p h_mn − ∂_j h_nq E^q_mp − ∂_j h_mn F_p.
pub fn d_chris_contracted(e: &mut impl Conformal) -> Table {
    let mut big_e = [[[0; 3]; 3]; 3];
    for q in R3 {
        for m in R3 {
            for p in R3 {
                let t: Vec<N> = R3
                    .iter()
                    .map(|&r| {
                        let g = e.ginv(q, r);
                        let d = e.dh(m, p, r);
                        e.dag().mul(g, d)
                    })
                    .collect();
                big_e[q as usize][m as usize][p as usize] = e.dag().sum(&t);
            }
        }
    }
    let f: Vec<N> = R3
        .iter()
        .map(|&p| {
            let t: Vec<N> = R3
                .iter()
                .map(|&q| big_e[q as usize][p as usize][q as usize])
                .collect();
            e.dag().sum(&t)
        })
        .collect();
    let mut gmj = [[0; 3]; 3];
    for m in R3 {
        for j in R3 {
            let mut outer = Vec::new();
            for n in R3 {
                for p in R3 {
                    let mut sub = Vec::new();
                    for q in R3 {
                        let d = e.dh(n, q, j);
                        sub.push(e.dag().mul(d, big_e[q as usize][m as usize][p as usize]));
                    }
                    let d = e.dh(m, n, j);
                    sub.push(e.dag().mul(d, f[p as usize]));
                    let s = e.dag().sum(&sub);
                    let hh = e.ddh(m, n, j, p);
                    let t = e.dag().sub(hh, s);
                    let g = e.ginv(n, p);
                    outer.push(e.dag().mul(g, t));
                }
            }
            gmj[m as usize][j as usize] = e.dag().sum(&outer);
        }
    }
    let mut comps = Vec::with_capacity(9);
    for i in R3 {
        for j in R3 {
            let t: Vec<N> = R3
                .iter()
                .map(|&m| {
                    let g = e.ginv(i, m);
                    e.dag().mul(g, gmj[m as usize][j as usize])
                })
                .collect();
            comps.push(e.dag().sum(&t));
        }
    }
    Table {
        pos: vec![Pos::Up, Pos::Lo],
        comps,
    }
}

/// The Ricci tensor of the conformal decomposition, R_ij = (R^χ_ij + χ R̂_ij)/χ (GRChombo
/// `compute_ricci_Z` with Z = 0), with Γ^k and ∂_j Γ^k taken from `src`.
pub fn ricci(e: &mut impl Conformal, src: GammaSource) -> Table {
    let lll = chris_lll(e);
    let ull = chris_ull(e);
    let (gam, dgam): (Vec<N>, Vec<N>) = match src {
        GammaSource::Field(fi) => {
            let g = R3.iter().map(|&k| e.vector(fi, k)).collect();
            let mut dg = Vec::new();
            for k in R3 {
                for j in R3 {
                    dg.push(e.d_vector(fi, k, j));
                }
            }
            (g, dg)
        }
        GammaSource::Metric => (chris_contracted(e).comps, d_chris_contracted(e).comps),
    };
    let chi = e.chi();
    let dchi: Vec<N> = R3.iter().map(|&k| e.d_chi(&[k])).collect();
    // D̃_i D̃_j χ = ∂_i∂_j χ − Γ^m_ij ∂_m χ
    let mut ddchi = Vec::new();
    for i in R3 {
        for j in R3 {
            let d2 = e.d_chi(&[i, j]);
            let t: Vec<N> = R3
                .iter()
                .map(|&m| e.dag().mul(ull.at(&[m, i, j]), dchi[m as usize]))
                .collect();
            let s = e.dag().sum(&t);
            ddchi.push(e.dag().sub(d2, s));
        }
    }
    let mut box_chi = Vec::new();
    let mut dchi_dot = Vec::new();
    for k in R3 {
        for l in R3 {
            let g = e.ginv(k, l);
            box_chi.push(e.dag().mul(g, ddchi[(k * 3 + l) as usize]));
            let dd = e.dag().mul(dchi[k as usize], dchi[l as usize]);
            dchi_dot.push(e.dag().mul(g, dd));
        }
    }
    let box_chi = e.dag().sum(&box_chi);
    let dchi_dot = e.dag().sum(&dchi_dot);
    let half = e.dag().c(0.5);
    let two_chi = e.dag().add(chi, chi);
    let inv_two_chi = e.dag().recip(two_chi);
    let inv_chi = e.dag().recip(chi);
    // P_jk^l = h^lm Γ_jkm
    let mut p_raised = [[[0; 3]; 3]; 3];
    for j in R3 {
        for k in R3 {
            for l in R3 {
                let t: Vec<N> = R3
                    .iter()
                    .map(|&m| {
                        let g = e.ginv(l, m);
                        e.dag().mul(g, lll.at(&[j, k, m]))
                    })
                    .collect();
                p_raised[j as usize][k as usize][l as usize] = e.dag().sum(&t);
            }
        }
    }
    // R_ij is symmetric: compute i <= j and mirror.
    let mut comps = vec![0; 9];
    for i in R3 {
        for j in i..3 {
            let hij = e.h(i, j);
            // R^χ_ij (d = 3)
            let a = e.dag().mul(hij, box_chi);
            let a = e.dag().add(ddchi[(i * 3 + j) as usize], a);
            let b = e.dag().mul(dchi[i as usize], dchi[j as usize]);
            let three = e.dag().c(3.0);
            let c = e.dag().mul(hij, dchi_dot);
            let c = e.dag().mul(three, c);
            let bc = e.dag().add(b, c);
            let bc = e.dag().mul(bc, inv_two_chi);
            let rchi = e.dag().sub(a, bc);
            let rchi = e.dag().mul(half, rchi);
            // R̂_ij
            let mut terms = Vec::new();
            for k in R3 {
                for l in R3 {
                    let g = e.ginv(k, l);
                    let d2 = e.ddh(i, j, k, l);
                    let t = e.dag().mul(g, d2);
                    let nh = e.dag().c(-0.5);
                    terms.push(e.dag().mul(nh, t));
                }
            }
            for k in R3 {
                let hki = e.h(k, i);
                let hkj = e.h(k, j);
                let t1 = e.dag().mul(hki, dgam[(k * 3 + j) as usize]);
                let t2 = e.dag().mul(hkj, dgam[(k * 3 + i) as usize]);
                let t = e.dag().add(t1, t2);
                terms.push(e.dag().mul(half, t));
                let d = e.dh(i, j, k);
                let t3 = e.dag().mul(gam[k as usize], d);
                terms.push(e.dag().mul(half, t3));
            }
            // h^lm (Γ^k_li Γ_jkm + Γ^k_lj Γ_ikm + Γ^k_il Γ_kjm) with P_jk^l = h^lm Γ_jkm:
            // Γ^k_li P_jk^l + Γ^k_lj P_ik^l + Γ^k_il P_kj^l.
            for k in R3 {
                for l in R3 {
                    terms.push(e.dag().mul(
                        ull.at(&[k, l, i]),
                        p_raised[j as usize][k as usize][l as usize],
                    ));
                    terms.push(e.dag().mul(
                        ull.at(&[k, l, j]),
                        p_raised[i as usize][k as usize][l as usize],
                    ));
                    terms.push(e.dag().mul(
                        ull.at(&[k, i, l]),
                        p_raised[k as usize][j as usize][l as usize],
                    ));
                }
            }
            let rhat = e.dag().sum(&terms);
            let cr = e.dag().mul(chi, rhat);
            let num = e.dag().add(rchi, cr);
            let r = e.dag().mul(num, inv_chi);
            comps[(i * 3 + j) as usize] = r;
            comps[(j * 3 + i) as usize] = r;
        }
    }
    Table {
        pos: vec![Pos::Lo, Pos::Lo],
        comps,
    }
}

/// The physical metric γ_ij = h_ij / χ.
pub fn physical_metric(e: &mut impl Conformal) -> Table {
    let chi = e.chi();
    let mut comps = Vec::with_capacity(9);
    for i in R3 {
        for j in R3 {
            let hij = e.h(i, j);
            comps.push(e.dag().div(hij, chi));
        }
    }
    Table {
        pos: vec![Pos::Lo, Pos::Lo],
        comps,
    }
}

/// The inverse physical metric γ^ij = χ h^ij.
pub fn physical_inverse_metric(e: &mut impl Conformal) -> Table {
    let chi = e.chi();
    let mut comps = Vec::with_capacity(9);
    for i in R3 {
        for j in R3 {
            let g = e.ginv(i, j);
            comps.push(e.dag().mul(chi, g));
        }
    }
    Table {
        pos: vec![Pos::Up, Pos::Up],
        comps,
    }
}
