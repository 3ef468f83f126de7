//! WGSL validation shared by the tests of generated shaders (`gr-core`'s `wgsl_validate` and
//! the formulations of `gr-examples`, which include this file by path): naga parses and
//! validates each shader (with the FLOAT64 capability where used), and `spirv-val` (Debian's
//! spirv-tools) checks naga's SPIR-V; the check fails when `spirv-val` is missing.

use gr_core::WgslShaders;
use naga::valid::{Capabilities, ValidationFlags, Validator};

/// Validates one shader; `name` labels the failure messages and the temporary file.
pub fn validate(name: &str, src: &str, f64: bool) {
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

/// Validates the forward, adjoint and gather shaders of one kernel in one precision.
pub fn validate_set(kernel: &str, prec: &str, s: &WgslShaders, f64: bool) {
    for (pass, src) in [
        ("forward", s.forward),
        ("adjoint", s.adjoint),
        ("gather", s.gather),
    ] {
        validate(&format!("{kernel}-{prec}-{pass}"), src, f64);
    }
}
