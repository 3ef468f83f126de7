//! `f64` polyfills of the DSL's transcendental functions for the WGSL shaders: naga 30 emits
//! invalid SPIR-V for WGSL's own `f64` `exp`, `log`, `pow` and `tanh`, so the `f64` shaders
//! call these instead (the `f32` shaders keep the built-ins). [`prelude`] writes the ones a
//! shader uses, with the helpers they call, ahead of its code.
//!
//! They are written with the operations that are right on `f64` through naga 30 and Mesa's
//! lavapipe (`+ - * /`, comparisons, `select`, `floor`, `trunc`, `abs`, `sqrt`, `ldexp`,
//! conversions) and assume little of the shader compiler:
//! - no `f64` bit access: WGSL has no `f64` bitcast to `vec2<u32>`, and naga 30's `f64`
//!   `frexp` needs `i64` (`SHADER_INT64`); exponents are found by comparisons
//!   (`gr_frexp`), NaN by the bits of `f32(x)` (`gr_isnan`; Mesa folds `x != x` to false);
//! - no fused multiply-add: WGSL's `fma` is two roundings on lavapipe, so exact products are
//!   Dekker's (`gr_two_prod`, from Veltkamp's split `gr_split`);
//! - sums kept in the order written: with no `precise` in WGSL, Mesa rewrites
//!   `(a + b) - a` to `b` and `(a·b + c·d) + e` to `(a·b + e) + c·d`. A factor `gr_one(x)`,
//!   exactly 1 but opaque to the compiler, stops both where the order matters.
//!
//! Measured on lavapipe against the CPU's libm (glibc) over every binade and the special
//! values (`gr-core/tests/gpu.rs`): `exp`, `ln` and `pow` within 1 ulp (fdlibm's algorithms,
//! error < 1 ulp), `tanh` within 2 (it is within 0.52 ulp of the exact value; glibc's `tanh`
//! is up to about 2 ulp off it).

/// A WGSL function of the `f64` shaders.
pub struct Polyfill {
    /// Its WGSL name.
    pub name: &'static str,
    /// The helpers it calls.
    deps: &'static [&'static Polyfill],
    /// Its WGSL text.
    src: &'static str,
}

/// The WGSL text of `used` and of the helpers they call, each once, callees first; empty
/// when `used` is.
pub fn prelude(used: &[&'static Polyfill]) -> String {
    fn visit(p: &'static Polyfill, done: &mut Vec<&'static str>, out: &mut String) {
        if done.contains(&p.name) {
            return;
        }
        for d in p.deps {
            visit(d, done, out);
        }
        done.push(p.name);
        out.push('\n');
        out.push_str(p.src);
    }
    let (mut done, mut out) = (Vec::new(), String::new());
    for p in used {
        visit(p, &mut done, &mut out);
    }
    out
}

/// `gr_one(x)`: 1, computed from `x` so that the compiler cannot prove it is 1.
const ONE: Polyfill = Polyfill {
    name: "gr_one",
    deps: &[],
    src: r"// 1, computed from `x` so that the shader compiler cannot prove it is 1: a factor that keeps
// the error terms of compensated sums and the order of sums (Mesa rewrites (a + b) - a to b).
fn gr_one(x: f64) -> f64 {
    return f64(u32(x >= 0.0lf) | 1u);
}
",
};

/// `gr_split(v, c, one)`: Veltkamp's split, `v` rounded to 53 − s bits for `c = 2^s + 1`.
const SPLIT: Polyfill = Polyfill {
    name: "gr_split",
    deps: &[],
    src: r"// `v` rounded to 53 - s significant bits, c = 2^s + 1 (Veltkamp's split; |v| < 2^(1023 - s)).
// `one` is `gr_one` of an input.
fn gr_split(v: f64, c: f64, one: f64) -> f64 {
    let t = c * v;
    return t * one - (t - v);
}
",
};

/// `gr_two_prod(a, b, one)`: `a·b = p + e` exactly (Dekker).
const TWO_PROD: Polyfill = Polyfill {
    name: "gr_two_prod",
    deps: &[&SPLIT],
    src: r"// a b = p + e exactly, as vec2(p, e) (Dekker's product: WGSL's `fma` need not be fused).
fn gr_two_prod(a: f64, b: f64, one: f64) -> vec2<f64> {
    let p = a * b;
    let ah = gr_split(a, 134217729.0lf, one);
    let bh = gr_split(b, 134217729.0lf, one);
    let al = a - ah;
    let bl = b - bh;
    return vec2<f64>(p, ((ah * bh - p) + ah * bl + al * bh) + al * bl);
}
",
};

/// `gr_isnan(x)`: whether `x` is NaN.
const ISNAN: Polyfill = Polyfill {
    name: "gr_isnan",
    deps: &[],
    src: r"// Whether `x` is NaN, by the bits of f32(x) (Mesa folds x != x to false).
fn gr_isnan(x: f64) -> bool {
    return (bitcast<u32>(f32(x)) & 0x7fffffffu) > 0x7f800000u;
}
",
};

/// `gr_frexp(x)`: `x = m · 2^e`, `1 <= m < 2`, for finite `x > 0`.
const FREXP: Polyfill = Polyfill {
    name: "gr_frexp",
    deps: &[],
    src: r"// x = m 2^e with 1 <= m < 2, for finite x > 0 (subnormals too). Exact: every step scales by
// a power of two.
struct GrFrexp {
    m: f64,
    e: i32,
}

fn gr_frexp(x: f64) -> GrFrexp {
    var m = x;
    var e = 0;
    if (m < 2.2250738585072014e-308lf) { m = m * 1.8014398509481984e16lf; e = -54; }
    if (m >= 1.3407807929942597e154lf) { m = m * 7.458340731200207e-155lf; e = e + 512; }
    if (m >= 1.157920892373162e77lf) { m = m * 8.636168555094445e-78lf; e = e + 256; }
    if (m >= 3.402823669209385e38lf) { m = m * 2.938735877055719e-39lf; e = e + 128; }
    if (m >= 1.8446744073709552e19lf) { m = m * 5.421010862427522e-20lf; e = e + 64; }
    if (m >= 4294967296.0lf) { m = m * 2.3283064365386963e-10lf; e = e + 32; }
    if (m >= 65536.0lf) { m = m * 1.52587890625e-5lf; e = e + 16; }
    if (m >= 256.0lf) { m = m * 0.00390625lf; e = e + 8; }
    if (m >= 16.0lf) { m = m * 0.0625lf; e = e + 4; }
    if (m >= 4.0lf) { m = m * 0.25lf; e = e + 2; }
    if (m >= 2.0lf) { m = m * 0.5lf; e = e + 1; }
    if (m < 1.4916681462400413e-154lf) { m = m * 1.3407807929942597e154lf; e = e - 512; }
    if (m < 1.727233711018889e-77lf) { m = m * 1.157920892373162e77lf; e = e - 256; }
    if (m < 5.877471754111438e-39lf) { m = m * 3.402823669209385e38lf; e = e - 128; }
    if (m < 1.0842021724855044e-19lf) { m = m * 1.8446744073709552e19lf; e = e - 64; }
    if (m < 4.656612873077393e-10lf) { m = m * 4294967296.0lf; e = e - 32; }
    if (m < 3.0517578125e-5lf) { m = m * 65536.0lf; e = e - 16; }
    if (m < 0.0078125lf) { m = m * 256.0lf; e = e - 8; }
    if (m < 0.125lf) { m = m * 16.0lf; e = e - 4; }
    if (m < 0.5lf) { m = m * 4.0lf; e = e - 2; }
    if (m < 1.0lf) { m = m * 2.0lf; e = e - 1; }
    return GrFrexp(m, e);
}
",
};

/// `gr_exp(x)`: fdlibm's `e_exp.c`, error < 1 ulp.
pub const EXP: Polyfill = Polyfill {
    name: "gr_exp",
    deps: &[],
    src: r"// exp(x): fdlibm's e_exp.c (x = k ln2 + r, |r| <= ln2 / 2, a rational approximation of exp(r),
// scaled by 2^k), error < 1 ulp.
fn gr_exp(x: f64) -> f64 {
    // Overflow, +inf and NaN; underflow and -inf.
    if (!(x <= 709.782712893384lf)) { return x * 1.0e306lf; }
    if (x < -745.1332191019411lf) { return 0.0lf; }
    let ax = abs(x);
    if (ax < 3.725290298461914e-9lf) { return 1.0lf + x; }
    var hi = x;
    var lo = 0.0lf;
    var k = 0;
    if (ax >= 0.3465735912322998lf) {
        let neg = x < 0.0lf;
        if (ax < 1.0397205352783203lf) {
            hi = x - select(6.93147180369123816490e-01lf, -6.93147180369123816490e-01lf, neg);
            lo = select(1.90821492927058770002e-10lf, -1.90821492927058770002e-10lf, neg);
            k = select(1, -1, neg);
        } else {
            let t = trunc(1.44269504088896338700lf * x + select(0.5lf, -0.5lf, neg));
            hi = x - t * 6.93147180369123816490e-01lf;
            lo = t * 1.90821492927058770002e-10lf;
            k = i32(t);
        }
    }
    let r = hi - lo;
    let t = r * r;
    let c = r - t * (1.66666666666666019037e-01lf + t * (-2.77777777770155933842e-03lf
        + t * (6.61375632143793436117e-05lf + t * (-1.65339022054652515390e-06lf
        + t * 4.13813679705723846039e-08lf))));
    if (k == 0) { return 1.0lf - ((r * c) / (c - 2.0lf) - r); }
    return ldexp(1.0lf - ((lo - (r * c) / (2.0lf - c)) - hi), k);
}
",
};

/// `gr_log(x)`: the natural logarithm, fdlibm's `e_log.c`, error < 1 ulp.
pub const LOG: Polyfill = Polyfill {
    name: "gr_log",
    deps: &[&ONE, &FREXP],
    src: r"// ln(x): fdlibm's e_log.c (x = 2^k (1 + f), sqrt(2)/2 < 1 + f < sqrt(2), a polynomial in
// s = f / (2 + f)), error < 1 ulp.
fn gr_log(x: f64) -> f64 {
    // ln(±0) = -inf; ln(x < 0) and ln(NaN) are NaN (the square root of the same); ln(inf) = inf.
    if (!(x > 0.0lf)) { return select(sqrt(x), -1.0lf / abs(x), x == 0.0lf); }
    if (x > 1.7976931348623157e308lf) { return x; }
    let fr = gr_frexp(x);
    var m = fr.m;
    var k = fr.e;
    // fdlibm's choice between its two formulas, by the leading bits of m.
    let near_sqrt2 = m >= 1.3799991607666016lf && m < 1.4200000762939453lf;
    if (m >= 1.4142112731933594lf) { m = m * 0.5lf; k = k + 1; }
    let f = m - 1.0lf;
    // `* one` keeps fdlibm's order of the sums.
    let one = gr_one(x);
    let dk = f64(k);
    let ln2_hi = 6.93147180369123816490e-01lf;
    let ln2_lo = 1.90821492927058770002e-10lf;
    if (f >= -9.5367431640625e-7lf && f < 9.5367431640625e-7lf) {
        if (f == 0.0lf) { return dk * ln2_hi + dk * ln2_lo; }
        let rr = f * f * (0.5lf - 0.33333333333333333lf * f);
        if (k == 0) { return f - rr; }
        return dk * ln2_hi - ((rr - dk * ln2_lo) * one - f);
    }
    let s = f / (2.0lf + f);
    let z = s * s;
    let w = z * z;
    let t1 = w * (3.999999999940941908e-01lf + w * (2.222219843214978396e-01lf
        + w * 1.531383769920937332e-01lf));
    let t2 = z * (6.666666666666735130e-01lf + w * (2.857142874366239149e-01lf
        + w * (1.818357216161805012e-01lf + w * 1.479819860511658591e-01lf)));
    let r = t2 + t1;
    if (near_sqrt2) {
        let hfsq = 0.5lf * f * f;
        if (k == 0) { return f - (hfsq - s * (hfsq + r)) * one; }
        return dk * ln2_hi - ((hfsq - (s * (hfsq + r) + dk * ln2_lo) * one) * one - f);
    }
    if (k == 0) { return f - s * (f - r); }
    return dk * ln2_hi - ((s * (f - r) - dk * ln2_lo) * one - f);
}
",
};

/// `gr_pow(x, y)`: fdlibm's `e_pow.c` with C99's special cases, error < 1 ulp (but for
/// x within 2^-20 of 1 and |y| > 2^31, where fdlibm's series loses 10 bits, the general case).
pub const POW: Polyfill = Polyfill {
    name: "gr_pow",
    deps: &[&ONE, &SPLIT, &ISNAN, &FREXP],
    src: r"// x^y: fdlibm's e_pow.c (log2(x) and y log2(x) in two parts; the parts that must multiply
// exactly are rounded to 21 bits by `gr_split`), error < 1 ulp, with the special cases of C99's
// pow: x^±0 = 1^y = 1 (NaN too), (-1)^±inf = 1, (x < 0)^(not an integer) = NaN, and the signs
// of 0 and inf from ±0 and ±inf to integer powers.
fn gr_pow(x: f64, y: f64) -> f64 {
    let one = gr_one(x);
    if (y == 0.0lf || x == 1.0lf) { return 1.0lf; }
    if (gr_isnan(x) || gr_isnan(y)) { return x + y; }
    let ax = abs(x);
    let ay = abs(y);
    let big = 1.7976931348623157e308lf;
    // x < 0 or x = -0 (1/x = -inf).
    let neg = x < 0.0lf || (x == 0.0lf && 1.0lf / x < 0.0lf);
    // y: 0 not an integer, 1 odd, 2 even (known where x is negative only).
    var yisint = 0;
    if (neg) {
        if (ay >= 9007199254740992.0lf) {
            yisint = 2;
        } else if (ay >= 1.0lf && floor(ay) == ay) {
            yisint = select(1, 2, floor(0.5lf * ay) == 0.5lf * ay);
        }
    }
    if (ay > big) {
        if (ax == 1.0lf) { return 1.0lf; }
        if (ax > 1.0lf) { return select(0.0lf, y, y > 0.0lf); }
        return select(0.0lf, -y, y < 0.0lf);
    }
    if (y == 1.0lf) { return x; }
    if (y == -1.0lf) { return 1.0lf / x; }
    if (y == 2.0lf) { return x * x; }
    if (y == 0.5lf && !neg) { return sqrt(x); }
    // x = ±0, ±inf, ±1.
    if (ax == 0.0lf || ax > big || ax == 1.0lf) {
        var z = ax;
        if (y < 0.0lf) { z = 1.0lf / z; }
        if (neg) {
            if (ax == 1.0lf && yisint == 0) {
                z = sqrt(-z);
            } else if (yisint == 1) {
                z = -z;
            }
        }
        return z;
    }
    // (x < 0)^(not an integer) is NaN (the square root of a negative number).
    if (neg && yisint == 0) { return sqrt(x); }
    let s = select(1.0lf, -1.0lf, neg && yisint == 1);
    if (ay >= 2147485696.0lf) {
        // |y| > 2^31: over- or underflow unless x is within 2^-20 of 1 (where fdlibm's series
        // for log2(x) loses 10 bits: its ivln2_h t is not exact; the general case follows).
        if (ay >= 1.8446761665895596e19lf) {
            if ((ax < 1.0lf) == (y < 0.0lf)) { return ay * 1.0e300lf; }
            return 0.0lf;
        }
        if (ax < 0.9999995231628418lf) {
            if (y < 0.0lf) { return s * ay * 1.0e300lf; }
            return select(0.0lf, -0.0lf, s < 0.0lf);
        }
        if (ax >= 1.0000009536743164lf) {
            if (y > 0.0lf) { return s * ay * 1.0e300lf; }
            return select(0.0lf, -0.0lf, s < 0.0lf);
        }
    }
    // log2(x) = t1 + t2 = n + log2(m), m in [sqrt(3)/2, sqrt(3)), from s = (m - bp) / (m + bp).
    let fr = gr_frexp(ax);
    var m = fr.m;
    var n = fr.e;
    var k = 0;
    if (m >= 1.7320499420166016lf) {
        m = m * 0.5lf;
        n = n + 1;
    } else if (m >= 1.224745750427246lf) {
        k = 1;
    }
    let bp = select(1.0lf, 1.5lf, k == 1);
    let dp_h = select(0.0lf, 5.84962487220764160156e-01lf, k == 1);
    let dp_l = select(0.0lf, 1.35003920212974897128e-08lf, k == 1);
    var u = m - bp;
    var v = 1.0lf / (m + bp);
    let ss = u * v;
    let s_h = gr_split(ss, 4294967297.0lf, one);
    var t_h = gr_split(m + bp, 4294967297.0lf, one);
    var t_l = m - (t_h - bp);
    let s_l = v * ((u - s_h * t_h) - s_h * t_l);
    var s2 = ss * ss;
    var r = s2 * s2 * (5.99999999999994648725e-01lf + s2 * (4.28571428578550184252e-01lf
        + s2 * (3.33333329818377432918e-01lf + s2 * (2.72728123808534006489e-01lf
        + s2 * (2.30660745775561754067e-01lf + s2 * 2.06975017800338417784e-01lf)))));
    r = r + s_l * (s_h + ss);
    s2 = s_h * s_h;
    t_h = gr_split(3.0lf + s2 + r, 4294967297.0lf, one);
    t_l = r - ((t_h - 3.0lf) - s2);
    u = s_h * t_h;
    v = s_l * t_h + t_l * ss;
    let q_h = gr_split(u + v, 4294967297.0lf, one);
    let q_l = v - (q_h - u);
    // cp_h + cp_l = 2 / (3 ln 2)
    let z_h = 9.61796700954437255859e-01lf * q_h;
    let z_l = -7.02846165095275826516e-09lf * q_h + q_l * 9.61796693925975554329e-01lf + dp_l;
    let tn = f64(n);
    let t1 = gr_split(((z_h + z_l) + dp_h) + tn, 4294967297.0lf, one);
    let t2 = z_l - (((t1 - tn) - dp_h) - z_h);
    // y log2(x) = p_h + p_l.
    let y1 = gr_split(y, 4294967297.0lf, one);
    let p_l = (y - y1) * t1 + y * t2;
    var p_h = y1 * t1;
    var z = p_l + p_h;
    // Overflow and underflow (8.0085662595372944372e-17 = -(1024 - log2(ovfl + 0.5 ulp))).
    if (z >= 1024.0lf) {
        if (z > 1024.0lf || p_l + 8.0085662595372944372e-17lf > z - p_h * one) {
            return s * z * 1.0e306lf;
        }
    } else if (z <= -1075.0lf) {
        if (z < -1075.0lf || p_l <= z - p_h * one) { return select(0.0lf, -0.0lf, s < 0.0lf); }
    }
    // 2^(p_h + p_l) = 2^n exp((p_h - n + p_l) ln 2), |p_h - n| <= 1/2.
    let nf = floor(z + 0.5lf);
    p_h = p_h - nf;
    let t = gr_split(p_l + p_h, 4294967297.0lf, one);
    let e_h = t * 6.93147182464599609375e-01lf;
    let e_l = (p_l - (t - p_h)) * 6.93147180559945286227e-01lf + t * -1.90465429995776804525e-09lf;
    z = e_h + e_l;
    let w = e_l - (z - e_h * one);
    let tt = z * z;
    let c = z - tt * (1.66666666666666019037e-01lf + tt * (-2.77777777770155933842e-03lf
        + tt * (6.61375632143793436117e-05lf + tt * (-1.65339022054652515390e-06lf
        + tt * 4.13813679705723846039e-08lf))));
    let rr = (z * c) / (c - 2.0lf) - (w + z * w);
    return s * ldexp(1.0lf - (rr - z), i32(nf));
}
",
};

/// `gr_tanh(x)`: `−m / (2 + m)`, `m = expm1(−2|x|)`, in double-double arithmetic: error
/// < 0.52 ulp.
pub const TANH: Polyfill = Polyfill {
    name: "gr_tanh",
    deps: &[&ONE, &TWO_PROD],
    src: r"// tanh(x) = -m / (2 + m), m = expm1(-2|x|), in double-double arithmetic: error < 0.52 ulp.
fn gr_tanh(x: f64) -> f64 {
    let ax = abs(x);
    // ±1 from |x| >= 22 (±inf too); x itself below 2^-27 (±0 too).
    if (ax >= 22.0lf) { return select(-1.0lf, 1.0lf, x > 0.0lf); }
    if (ax < 7.450580596923828e-9lf) { return x; }
    let one = gr_one(x);
    // v = -2|x| = k ln2 + r, |r| <= ln2 / 2, r + r_lo exactly.
    let v = -2.0lf * ax;
    let kf = floor(v * 1.44269504088896338700lf + 0.5lf);
    let hi = v - kf * 6.93147180369123816490e-01lf;
    let lo = kf * 1.90821492927058770002e-10lf;
    let r = hi - lo;
    let r_lo = (hi - r * one) - lo;
    // expm1(r) = r + r^2 / 2 + r^3 q(r) (Taylor to r^14) = m_hi + m_lo.
    let sq = gr_two_prod(r, r, one);
    let q = 0.16666666666666666lf + r * (0.041666666666666664lf + r * (0.008333333333333333lf
        + r * (0.001388888888888889lf + r * (0.0001984126984126984lf + r * (2.48015873015873e-05lf
        + r * (2.7557319223985893e-06lf + r * (2.755731922398589e-07lf + r * (2.505210838544172e-08lf
        + r * (2.08767569878681e-09lf + r * (1.6059043836821613e-10lf
        + r * 1.1470745597729725e-11lf))))))))));
    let h = 0.5lf * sq.x;
    let s = r + h;
    let s_lo = (h - (s - r * one)) + (r_lo + (0.5lf * sq.y + r * r_lo) + r * sq.x * q);
    var m_hi = s + s_lo;
    var m_lo = s_lo - (m_hi - s * one);
    if (kf != 0.0lf) {
        // m = 2^k (1 + expm1(r)) - 1 = (2^k - 1) + 2^k expm1(r).
        let p = ldexp(1.0lf, i32(kf));
        let b = p - 1.0lf;
        let b_lo = p - (b + one);
        let a_hi = p * m_hi;
        let c = b + a_hi;
        let c_lo = (a_hi - (c - b * one)) + (b_lo + p * m_lo);
        m_hi = c + c_lo;
        m_lo = c_lo - (m_hi - c * one);
    }
    // tanh|x| = t_hi + t_lo = -m / d, d = d_hi + d_lo = 2 + m.
    let d_hi = 2.0lf + m_hi;
    let d_lo = (m_hi - (d_hi - 2.0lf * one)) + m_lo;
    let t_hi = -m_hi / d_hi;
    let pr = gr_two_prod(t_hi, d_hi, one);
    let t_lo = ((((-m_hi - pr.x) - pr.y) - m_lo) - t_hi * d_lo) / d_hi;
    let t = t_hi + t_lo;
    return select(-t, t, x > 0.0lf);
}
",
};

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn prelude_has_each_function_once_after_what_it_calls() {
        let p = prelude(&[&TANH, &POW, &LOG, &TANH]);
        let at = |name: &str| {
            let def = format!("fn {name}(");
            assert_eq!(p.matches(&def).count(), 1, "{name} in\n{p}");
            p.find(&def).unwrap()
        };
        for (callee, caller) in [
            ("gr_one", "gr_tanh"),
            ("gr_split", "gr_two_prod"),
            ("gr_two_prod", "gr_tanh"),
            ("gr_isnan", "gr_pow"),
            ("gr_frexp", "gr_pow"),
            ("gr_frexp", "gr_log"),
        ] {
            assert!(at(callee) < at(caller), "{callee} after {caller}");
        }
        assert!(!p.contains("fn gr_exp("));
        assert!(prelude(&[]).is_empty());
    }
}
