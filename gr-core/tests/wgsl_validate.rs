//! Every generated WGSL shader of the CCZ4 kernels and of kernels calling the transcendental
//! functions parses and validates under naga (with the FLOAT64 capability where used), and its
//! SPIR-V passes `spirv-val` (Debian's spirv-tools, installed by `.ci/run`; the test fails when
//! it is missing). In `f64` those functions are the generator's polyfills: naga 30 emits invalid
//! SPIR-V for WGSL's own `f64` `exp`, `log`, `pow` and `tanh`, which `spirv-val` would reject.

use gr_core::ccz4::{Ccz4AbsTerms, Ccz4Evolved, Ccz4EvolvedMatter, Ccz4Metric, Ccz4MetricMatter};
use gr_core::ccz4_rhs::{BssnRhs, Ccz4Rhs};
use gr_core::{KernelInfo, PointKernel, WgslShaders};

mod wgsl;

gr_core::constraint! {
    /// Every polyfilled function, in the forward shader and, through the derivatives (that of
    /// `pow` calls `pow` and `ln`), in the adjoint.
    pub struct Transcendentals;
    order 4;
    fields { a, b }
    E = exp(a) + ln(b) tanh(a) + pow(b, a);
}

fn check(info: KernelInfo) {
    let sets: [(&str, Result<WgslShaders, &str>, bool); 2] =
        [("f64", info.wgsl_f64, true), ("f32", info.wgsl_f32, false)];
    for (prec, shaders, f64) in sets {
        let s = shaders.unwrap_or_else(|e| panic!("{}: no {prec} shaders: {e}", info.name));
        wgsl::validate_set(info.name, prec, &s, f64);
    }
}

/// Whether the code of `src` (comments aside) calls the function `f` (not merely one whose
/// name ends in `f`).
fn calls(src: &str, f: &str) -> bool {
    let call = format!("{f}(");
    src.lines()
        .map(|l| l.split("//").next().unwrap_or(""))
        .any(|l| {
            l.match_indices(&call)
                .any(|(i, _)| !l[..i].ends_with(|c: char| c.is_alphanumeric() || c == '_'))
        })
}

#[test]
fn ccz4_shaders_validate() {
    check(Ccz4Metric::INFO);
    check(Ccz4Evolved::INFO);
}

#[test]
fn matter_and_abs_term_shaders_validate() {
    check(Ccz4MetricMatter::INFO);
    check(Ccz4EvolvedMatter::INFO);
    check(Ccz4AbsTerms::INFO);
}

#[test]
fn transcendental_functions_have_f64_shaders_that_validate() {
    check(Transcendentals::INFO);
    // `pow` in the lapse condition.
    check(Ccz4Rhs::INFO);
    check(BssnRhs::INFO);
    let f64 = Transcendentals::INFO.wgsl_f64.unwrap();
    let f32 = Transcendentals::INFO.wgsl_f32.unwrap();
    for (builtin, polyfill) in [
        ("exp", "gr_exp"),
        ("log", "gr_log"),
        ("pow", "gr_pow"),
        ("tanh", "gr_tanh"),
    ] {
        for (pass, src) in [("forward", f64.forward), ("adjoint", f64.adjoint)] {
            assert!(
                calls(src, polyfill),
                "f64 {pass} does not call {polyfill}:\n{src}"
            );
            assert!(
                !calls(src, builtin),
                "f64 {pass} calls WGSL's {builtin}:\n{src}"
            );
        }
        assert!(
            calls(f32.forward, builtin) && !calls(f32.forward, polyfill),
            "f32 forward:\n{}",
            f32.forward
        );
    }
    // Each polyfill once, only where called.
    assert_eq!(f64.forward.matches("fn gr_one(").count(), 1);
    assert!(!f64.gather.contains("fn gr_"));
}
