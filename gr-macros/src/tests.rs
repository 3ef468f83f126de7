//! Regression tests of the pipeline on inputs the fuzz driver (`fuzz/`) found: each must give
//! a DSL error (or code), never a panic.

use crate::pipeline::generate;

/// The message of the error the pipeline gives for `input`.
fn error(input: &str) -> String {
    let ts = input.parse().expect("tokens");
    match generate(ts) {
        Ok(_) => panic!("no error for {input}"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn name_of_indices_only() {
    let e = error("pub struct Kern; fields { _ij } X = 1;");
    assert!(e.contains("only indices"), "{e}");
}

/// The generated code for `input`, as text.
fn code(input: &str) -> String {
    match generate(input.parse().expect("tokens")) {
        Ok(ts) => ts.to_string(),
        Err(e) => panic!("{e} for {input}"),
    }
}

#[test]
fn non_finite_constants_are_errors() {
    for c in [
        "1/0",
        "ln(0)",
        "exp(1000)",
        "sqrt(-1)",
        "0/0",
        "1e200 1e200",
    ] {
        let e = error(&format!("pub struct Kern; fields {{ K }} X = K + {c};"));
        assert!(e.contains("must be finite"), "{c}: {e}");
    }
}

#[test]
fn the_crate_path_is_the_given_one() {
    let c = code("crate = my::path; pub struct Kern; fields { K } X = K;");
    assert!(c.contains("impl my :: path :: PointKernel for Kern"), "{c}");
    assert!(!c.contains("gr_core"), "{c}");
    let c = code("pub struct Kern; fields { K } X = K;");
    assert!(c.contains("impl :: gr_core :: PointKernel for Kern"), "{c}");
}

#[test]
fn parameter_defaults_are_emitted() {
    let c = code("pub struct Kern; fields { K } params { a = 1, b, c = -2/3, e = 0.00035 } X = K;");
    assert!(
        c.contains("param_defaults : & [1.0f64 , 0.0f64 , - 0.6666666666666666f64 , 0.00035f64]"),
        "{c}"
    );
}

#[test]
fn the_dump_directory_is_declared_to_rustc() {
    let c = code("pub struct Kern; fields { K } X = K;");
    assert!(c.contains("option_env ! (\"GR_KERNEL_DUMP_DIR\")"), "{c}");
}

#[test]
fn tanh_is_a_built_in_function() {
    let c = code("pub struct Kern; fields { K } X = tanh(K);");
    assert!(c.contains("Real :: tanh"), "{c}");
    // The f64 shaders call the polyfill (naga 30 has no correct f64 tanh), the f32 ones WGSL's.
    assert!(c.contains("gr_tanh("), "{c}");
    assert!(c.contains("tanh(clamp("), "{c}");
}

#[test]
fn new_user_mistakes_are_errors_at_the_token() {
    for (input, want) in [
        (
            "pub struct Kern; fields { K } params { eps_r } X = K;",
            "choose another name",
        ),
        (
            "pub struct Kern; fields { K, B_ij } X = K;",
            "`(symmetric)`",
        ),
        (
            "pub struct Kern; fields { a (conformal_factor), b (conformal_factor) } X = a;",
            "only one field can be the conformal factor",
        ),
        (
            "pub struct Kern; fields { K } X = K + Lambda;",
            "declare it in `params { }`",
        ),
        (
            "pub struct Kern; fields { K } let a = K X = a;",
            "missing `;`",
        ),
        (
            "pub struct Kern; fields { K } X = K Y_i = K;",
            "missing `;`",
        ),
        (
            "pub struct Kern; fields { K } let a = K fn f(x) = x; X = a;",
            "missing `;`",
        ),
        (
            "pub struct Kern; fields { h_ij (symmetric, metric) } X = gamma_ij gamma^ij;",
            "needs the conformal metric",
        ),
    ] {
        let e = error(input);
        assert!(e.contains(want), "{input}: {e}");
    }
}
