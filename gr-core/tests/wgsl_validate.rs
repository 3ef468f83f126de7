//! Every generated WGSL shader of the CCZ4 kernels parses and validates under naga (with the
//! FLOAT64 capability where used), and its SPIR-V passes `spirv-val` (Debian's spirv-tools,
//! installed by `.ci/run`; the test fails when it is missing).

use gr_core::ccz4::{Ccz4AbsTerms, Ccz4Evolved, Ccz4EvolvedMatter, Ccz4Metric, Ccz4MetricMatter};
use gr_core::{KernelInfo, PointKernel, WgslShaders};

mod wgsl;

fn check(info: KernelInfo) {
    let sets: [(&str, Result<WgslShaders, &str>, bool); 2] =
        [("f64", info.wgsl_f64, true), ("f32", info.wgsl_f32, false)];
    for (prec, shaders, f64) in sets {
        let s = shaders.unwrap_or_else(|e| panic!("{}: no {prec} shaders: {e}", info.name));
        wgsl::validate_set(info.name, prec, &s, f64);
    }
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
