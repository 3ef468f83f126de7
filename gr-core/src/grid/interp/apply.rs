//! The executors on one field (one variable of one box, `N³` values in C order, z fastest):
//! the separable form (three 1-D passes) and the direct 3-D kernels, each with its exact
//! transpose (scatter form: every output cotangent is spread over the input points its value
//! read, so the transpose is the same loops with the roles of the arrays swapped).

/// A 1-D stencil: output `F·o + r` (o = 0..N−5, r = 0..F) is
/// `Σ_t w[r·taps + t] · in[o + first + t]`.
#[derive(Clone, Debug)]
pub(crate) struct Stencil1d {
    /// The refinement factor F.
    pub factor: usize,
    /// Offset of the first tap from `o` (the stencil base point is `o + 2`).
    pub first: usize,
    /// Taps per output point.
    pub taps: usize,
    /// Weights, `w[r·taps + t]`.
    pub w: Vec<f64>,
}

/// Input points per axis of the base positions `o` minus one: an axis of `N` points has
/// `N − SPAN` base positions (the 6-point stencil at `o..=o+5`).
pub(crate) const SPAN: usize = 5;

/// Points of the least-squares stencil per axis.
pub(crate) const K: usize = 6;

impl Stencil1d {
    /// One 1-D pass along the middle axis of a C-order `(a, l, b)` array `src` into the
    /// `(a, F·(l − 5), b)` array `dst` (overwritten).
    fn pass(&self, a: usize, l: usize, b: usize, src: &[f64], dst: &mut [f64]) {
        let (f, lo) = (self.factor, self.factor * (l - SPAN));
        dst.fill(0.0);
        for (s, d) in src
            .chunks_exact(l * b)
            .zip(dst.chunks_exact_mut(lo * b))
            .take(a)
        {
            for o in 0..l - SPAN {
                for r in 0..f {
                    let drow = &mut d[(f * o + r) * b..][..b];
                    for t in 0..self.taps {
                        let w = self.w[r * self.taps + t];
                        let srow = &s[(o + self.first + t) * b..][..b];
                        for (y, &x) in drow.iter_mut().zip(srow) {
                            *y += w * x;
                        }
                    }
                }
            }
        }
    }

    /// The transpose of [`Stencil1d::pass`]: `gsrc` (overwritten) from `gdst`.
    fn pass_t(&self, a: usize, l: usize, b: usize, gdst: &[f64], gsrc: &mut [f64]) {
        let (f, lo) = (self.factor, self.factor * (l - SPAN));
        gsrc.fill(0.0);
        for (s, d) in gsrc
            .chunks_exact_mut(l * b)
            .zip(gdst.chunks_exact(lo * b))
            .take(a)
        {
            for o in 0..l - SPAN {
                for r in 0..f {
                    let drow = &d[(f * o + r) * b..][..b];
                    for t in 0..self.taps {
                        let w = self.w[r * self.taps + t];
                        let srow = &mut s[(o + self.first + t) * b..][..b];
                        for (x, &y) in srow.iter_mut().zip(drow) {
                            *x += w * y;
                        }
                    }
                }
            }
        }
    }

    /// The separable interpolation of one field of `n³` values: passes along z, y, then x.
    /// With `delta`, the points of sub-position r = (0, 0, 0) then copy their base input
    /// value (PyInterpX's align_corners kernel).
    pub(crate) fn forward(&self, n: usize, delta: bool, src: &[f64], dst: &mut [f64]) {
        let m = self.factor * (n - SPAN);
        let mut t1 = vec![0.0; n * n * m];
        let mut t2 = vec![0.0; n * m * m];
        self.pass(n * n, n, 1, src, &mut t1);
        self.pass(n, n, m, &t1, &mut t2);
        self.pass(1, n, m * m, &t2, dst);
        if delta {
            self.for_each_delta(n, |i, o| dst[o] = src[i]);
        }
    }

    /// The transpose of [`Stencil1d::forward`]: the cotangent `gsrc` (overwritten) of the
    /// input from the cotangent `gdst` of the output.
    pub(crate) fn transpose(&self, n: usize, delta: bool, gdst: &[f64], gsrc: &mut [f64]) {
        let m = self.factor * (n - SPAN);
        let mut g = gdst.to_vec();
        if delta {
            // Those outputs do not depend on the passes.
            self.for_each_delta(n, |_, o| g[o] = 0.0);
        }
        let mut t2 = vec![0.0; n * m * m];
        let mut t1 = vec![0.0; n * n * m];
        self.pass_t(1, n, m * m, &g, &mut t2);
        self.pass_t(n, n, m, &t2, &mut t1);
        self.pass_t(n * n, n, 1, &t1, gsrc);
        if delta {
            self.for_each_delta(n, |i, o| gsrc[i] += gdst[o]);
        }
    }

    /// Calls `f(input index, output index)` (flat, C order) for every output point of
    /// sub-position (0, 0, 0) and its base input point `o + 2`.
    fn for_each_delta(&self, n: usize, mut f: impl FnMut(usize, usize)) {
        let (nb, fac) = (n - SPAN, self.factor);
        let m = fac * nb;
        for ox in 0..nb {
            for oy in 0..nb {
                for oz in 0..nb {
                    let i = ((ox + 2) * n + oy + 2) * n + oz + 2;
                    let o = ((fac * ox) * m + fac * oy) * m + fac * oz;
                    f(i, o);
                }
            }
        }
    }
}

/// Full 3-D kernels, one per sub-position `r = (rx·F + ry)·F + rz`, each `K³` weights with
/// `kernel[(a·K + b)·K + c]` multiplying input `(o_x + a, o_y + b, o_z + c)`.
#[derive(Clone, Debug)]
pub(crate) struct Kernels3d {
    /// The refinement factor F.
    pub factor: usize,
    /// The kernels.
    pub k: Vec<[f64; K * K * K]>,
}

impl Kernels3d {
    /// Visits every (sub-position kernel, output row) pair of a field of `n³` points as
    /// `f(kernel, ox, oy, base)`: the output row along z starts at flat index `base` and steps
    /// by F (one point per base position `oz`).
    fn rows(&self, n: usize, mut f: impl FnMut(&[f64; K * K * K], usize, usize, usize)) {
        let (fac, nb) = (self.factor, n - SPAN);
        let m = fac * nb;
        for rx in 0..fac {
            for ry in 0..fac {
                for rz in 0..fac {
                    let kern = &self.k[(rx * fac + ry) * fac + rz];
                    for ox in 0..nb {
                        for oy in 0..nb {
                            f(kern, ox, oy, ((fac * ox + rx) * m + fac * oy + ry) * m + rz);
                        }
                    }
                }
            }
        }
    }

    /// The interpolation of one field of `n³` values by the kernels.
    pub(crate) fn forward(&self, n: usize, src: &[f64], dst: &mut [f64]) {
        let (fac, nb) = (self.factor, n - SPAN);
        let mut acc = vec![0.0; nb];
        self.rows(n, |kern, ox, oy, base| {
            acc.fill(0.0);
            for a in 0..K {
                for b in 0..K {
                    let row = &src[((ox + a) * n + oy + b) * n..][..n];
                    for c in 0..K {
                        let w = kern[(a * K + b) * K + c];
                        for (y, &x) in acc.iter_mut().zip(&row[c..c + nb]) {
                            *y += w * x;
                        }
                    }
                }
            }
            for (oz, &v) in acc.iter().enumerate() {
                dst[base + fac * oz] = v;
            }
        });
    }

    /// The transpose of [`Kernels3d::forward`]: `gsrc` (overwritten) from `gdst`.
    pub(crate) fn transpose(&self, n: usize, gdst: &[f64], gsrc: &mut [f64]) {
        let (fac, nb) = (self.factor, n - SPAN);
        let mut g = vec![0.0; nb];
        gsrc.fill(0.0);
        self.rows(n, |kern, ox, oy, base| {
            for (oz, v) in g.iter_mut().enumerate() {
                *v = gdst[base + fac * oz];
            }
            for a in 0..K {
                for b in 0..K {
                    let row = &mut gsrc[((ox + a) * n + oy + b) * n..][..n];
                    for c in 0..K {
                        let w = kern[(a * K + b) * K + c];
                        for (x, &y) in row[c..c + nb].iter_mut().zip(&g) {
                            *x += w * y;
                        }
                    }
                }
            }
        });
    }
}
