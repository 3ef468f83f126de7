//! Compile-time errors of the `constraint!` DSL: every case in `tests/compile_fail/` must fail
//! to compile with the message and span recorded in its `.stderr` file.
//!
//! Regenerate the expected output after changing a message with
//! `TRYBUILD=overwrite cargo test --test dsl_errors`, and read the diff.

#[test]
fn compile_errors() {
    let t = trybuild::TestCases::new();
    t.compile_fail("tests/compile_fail/*.rs");
}
