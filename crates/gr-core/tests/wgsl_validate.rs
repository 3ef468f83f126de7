//! Every generated WGSL shader of the CCZ4 kernels parses and validates under naga (with the
//! FLOAT64 capability where used), and its SPIR-V passes `spirv-val` (Debian's spirv-tools,
//! installed by `.ci/run`; the test fails when it is missing).

use gr_core::ccz4::{Ccz4AbsTerms, Ccz4Evolved, Ccz4EvolvedMatter, Ccz4Metric, Ccz4MetricMatter};
use gr_core::{KernelInfo, PointKernel, WgslShaders};
use naga::valid::{Capabilities, ValidationFlags, Validator};

fn validate(name: &str, src: &str, f64: bool) {
    let module = naga::front::wgsl::parse_str(src)
        .unwrap_or_else(|e| panic!("{name}: {}", e.emit_to_string(src)));
    let caps = if f64 {
        Capabilities::FLOAT64
    } else {
        Capabilities::empty()
    };
    let info = Validator::new(ValidationFlags::all(), caps)
        .validate(&module)
        .unwrap_or_else(|e| panic!("{name}: {}", e.emit_to_string(src)));
    let words =
        naga::back::spv::write_vec(&module, &info, &naga::back::spv::Options::default(), None)
            .unwrap_or_else(|e| panic!("{name}: SPIR-V: {e}"));
    let path = std::env::temp_dir().join(format!("gr-wgsl-{}-{name}.spv", std::process::id()));
    std::fs::write(
        &path,
        words
            .iter()
            .flat_map(|w| w.to_le_bytes())
            .collect::<Vec<u8>>(),
    )
    .unwrap();
    let out = std::process::Command::new("spirv-val")
        .arg("--target-env")
        .arg("vulkan1.1")
        .arg(&path)
        .output()
        .expect(
            "spirv-val not found: install Debian's spirv-tools (`apt-get install spirv-tools`)",
        );
    let _ = std::fs::remove_file(&path);
    assert!(
        out.status.success(),
        "{name}: spirv-val: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

fn check(info: KernelInfo) {
    let sets: [(&str, Result<WgslShaders, &str>, bool); 2] =
        [("f64", info.wgsl_f64, true), ("f32", info.wgsl_f32, false)];
    for (prec, shaders, f64) in sets {
        let s = shaders.unwrap_or_else(|e| panic!("{}: no {prec} shaders: {e}", info.name));
        for (pass, src) in [
            ("forward", s.forward),
            ("adjoint", s.adjoint),
            ("gather", s.gather),
        ] {
            validate(&format!("{}-{prec}-{pass}", info.name), src, f64);
        }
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
