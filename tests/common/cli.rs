//! Running the `gr` binary and finding the shared data, for the command-line tests (each test
//! binary uses a subset, hence the `dead_code` allowance).
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use gr_core::{plotfile, Hierarchy};

/// Runs `gr` with `args`.
pub fn gr(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_gr"))
        .args(args)
        .output()
        .expect("cannot run the gr binary")
}

/// The standard output of a run, as text.
pub fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// The standard error of a run, as text.
pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// `../shared/data` of the project (the root package of the checkout).
pub fn data_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data")
}

/// The shared random state (2 boxes of 16³, dx = 1/16).
pub fn random_state() -> PathBuf {
    data_dir().join("random_state/random_state.dat")
}

/// A fresh, empty folder `<test binary>-<name>` in the target's temporary folder.
pub fn scratch(name: &str) -> PathBuf {
    let dir =
        Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("{}-{name}", env!("CARGO_CRATE_NAME")));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A path as a command-line argument.
pub fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Checks that a run failed as `gr` fails on bad input: exit code 1, an `error: ` report
/// without a panic, naming everything in `must_contain`.
pub fn assert_failure(o: &Output, must_contain: &[&str]) {
    let err = stderr(o);
    assert_eq!(o.status.code(), Some(1), "stderr: {err}");
    assert!(err.starts_with("error: "), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    for m in must_contain {
        assert!(err.contains(m), "`{m}` missing in: {err}");
    }
}

/// Every value of two plotfiles, bit for bit, on every level, whatever FAB files hold them.
pub fn assert_same_values(a: &Path, b: &Path) {
    let (x, y): (Hierarchy, Hierarchy) = (plotfile::read(a).unwrap(), plotfile::read(b).unwrap());
    assert_eq!(x.vars, y.vars);
    assert_eq!(x.time.to_bits(), y.time.to_bits());
    assert_eq!(x.levels.len(), y.levels.len());
    let xp: Vec<_> = x.levels.iter().flat_map(|l| &l.patches).collect();
    let yp: Vec<_> = y.levels.iter().flat_map(|l| &l.patches).collect();
    assert_eq!(xp.len(), yp.len());
    for (p, q) in xp.into_iter().zip(yp) {
        assert_eq!(p.bx, q.bx);
        assert!(
            p.data
                .iter()
                .zip(q.data.iter())
                .all(|(u, v)| u.to_bits() == v.to_bits()),
            "{} and {} differ in box {}",
            a.display(),
            b.display(),
            p.bx
        );
    }
}

/// The checkpoint before the failed step that `gr evolve`'s error `err` names ("evolution at
/// step N, ..."), which must be readable.
pub fn assert_checkpoint_before_failure(dir: &Path, err: &str) {
    let step: u64 = err
        .split("evolution at step ")
        .nth(1)
        .and_then(|r| r.split(',').next())
        .and_then(|n| n.parse().ok())
        .expect("the step in the message");
    let chk = dir.join(format!("chk{:05}", step - 1));
    assert!(
        plotfile::read(&chk).is_ok(),
        "{} kept: {err}",
        chk.display()
    );
}
