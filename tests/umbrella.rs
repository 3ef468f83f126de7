//! A crate that depends on `gr` alone compiles a `gr::constraint!` kernel: the generated code
//! names `gr_core` through the wrapper's `$crate`, not as `::gr_core`, which such a crate
//! could not resolve. The package (`tests/umbrella/lib.rs`) is written to a temporary folder
//! and checked by cargo, offline, with the workspace's lock file (the first run builds the
//! dependencies' metadata there; later runs reuse it).

use std::path::Path;
use std::process::Command;

#[test]
fn a_crate_depending_on_gr_alone_compiles_a_kernel() {
    let root = env!("CARGO_MANIFEST_DIR");
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("umbrella");
    std::fs::create_dir_all(dir.join("src")).expect("umbrella folder");
    let manifest = format!(
        "[package]\nname = \"umbrella\"\nversion = \"0.0.0\"\nedition = \"2021\"\npublish = false\n\n\
         [workspace]\n\n[dependencies]\ngr = {{ path = {root:?}, default-features = false }}\n"
    );
    std::fs::write(dir.join("Cargo.toml"), manifest).expect("Cargo.toml");
    std::fs::write(dir.join("src/lib.rs"), include_str!("umbrella/lib.rs")).expect("lib.rs");
    std::fs::copy(Path::new(root).join("Cargo.lock"), dir.join("Cargo.lock")).expect("lock");
    let out = Command::new(option_env!("CARGO").unwrap_or("cargo"))
        .args(["check", "--offline", "--quiet"])
        .current_dir(&dir)
        .env("CARGO_TARGET_DIR", dir.join("target"))
        .env_remove("GR_KERNEL_DUMP_DIR")
        .output()
        .expect("cargo runs");
    assert!(
        out.status.success(),
        "the umbrella crate does not compile:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
}
