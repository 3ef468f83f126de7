//! The ParmParse reader on GRTeclyn's own parameter files (`shared/data/grteclyn/`: the
//! BinaryBH regression test's `params_test.txt` and the `params.txt` of the AMR runs), and the
//! TOML form of `params_test.txt` against it, key by key.

use std::path::{Path, PathBuf};

use gr_core::parmparse::ParmParse;

const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data/grteclyn/");

fn data(rel: &str) -> PathBuf {
    Path::new(DATA).join(rel)
}

fn read(rel: &str) -> ParmParse {
    match ParmParse::read(&data(rel)) {
        Ok(p) => p,
        Err(e) => panic!("{e}"),
    }
}

/// `params_test.txt` in TOML, as a user would translate it.
const PARAMS_TEST_TOML: &str = r#"
verbosity = 1
output_path = "."
checkpoint_interval = 0
plot_interval = 8
massA = 0.5
massB = 0.5
offsetA = [-2, 0, 0]
offsetB = [2, 0, 0]
momentumA = [0.0, -0.1, 0.0]
momentumB = [0.0, 0.1, 0.0]
N_full = 32
L_full = 8
max_level = 0
regrid_interval = 0
max_grid_size = 16
block_factor = 16
isPeriodic = [0, 0, 0]
hi_boundary = [1, 1, 1]
lo_boundary = [1, 1, 2]
nonzero_asymptotic_vars = ["chi", "h11", "h22", "h33", "lapse"]
nonzero_asymptotic_values = [1.0, 1.0, 1.0, 1.0, 1.0]
dt_multiplier = 0.25
max_steps = 8
lapse_advec_coeff = 1.0
lapse_coeff = 2.0
lapse_power = 1.0
shift_advec_coeff = 1.0
shift_Gamma_coeff = 0.75
eta = 1.0
formulation = 0
kappa1 = 0.1
kappa2 = 0.0
kappa3 = 1.0
covariantZ4 = 1
sigma = 0.5
activate_extraction = true

[amr]
check_int = 0
plot_int = 8
derive_plot_vars = "ALL"
"#;

#[test]
fn params_test_values() {
    let p = read("regression/params_test.txt");
    assert_eq!(p.int("N_full").unwrap(), Some(32));
    assert_eq!(p.f64("L_full").unwrap(), Some(8.0));
    assert_eq!(p.int("L_full").unwrap(), Some(8));
    assert_eq!(p.ints("offsetA", 3).unwrap(), Some(vec![-2, 0, 0]));
    assert_eq!(p.f64s("offsetA", 3).unwrap(), Some(vec![-2.0, 0.0, 0.0]));
    assert_eq!(
        p.strings("nonzero_asymptotic_vars").unwrap().unwrap(),
        ["chi", "h11", "h22", "h33", "lapse"]
    );
    assert_eq!(p.ints("lo_boundary", 3).unwrap(), Some(vec![1, 1, 2]));
    assert_eq!(p.f64("dt_multiplier").unwrap(), Some(0.25));
    assert_eq!(p.int("amr.plot_int").unwrap(), Some(8));
    assert_eq!(p.f64s("momentumA", 3).unwrap(), Some(vec![0.0, -0.1, 0.0]));
    assert_eq!(p.f64("kappa2").unwrap(), Some(0.0)); // `0.`
    assert_eq!(p.f64("kappa3").unwrap(), Some(1.0)); // `1.`
    assert_eq!(p.bool("activate_extraction").unwrap(), Some(true));
    assert_eq!(p.bool("covariantZ4").unwrap(), Some(true));
    assert_eq!(p.string("output_path").unwrap().as_deref(), Some("."));
    assert_eq!(
        p.string("amr.derive_plot_vars").unwrap().as_deref(),
        Some("ALL")
    );
    assert_eq!(p.line("N_full"), Some(14));
    assert_eq!(p.line("activate_extraction"), Some(39));
    assert_eq!(p.keys().count(), 39);
    assert!(p.unused().contains(&"sigma".to_owned()));
    assert!(!p.unused().contains(&"N_full".to_owned()));
    // A wrong count names the file, the line, the key, what was expected and what was found.
    let e = p.ints("offsetA", 2).unwrap_err().to_string();
    assert!(
        e.ends_with("params_test.txt:10: offsetA: expected 2 integers, got `-2 0 0`"),
        "{e}"
    );
    let e = p.int("dt_multiplier").unwrap_err().to_string();
    assert!(
        e.contains("params_test.txt:25: dt_multiplier: expected one integer, got `0.25`"),
        "{e}"
    );
}

#[test]
fn amr_params() {
    for (rel, n_full, max_level, regrid, threshold) in [
        ("regression_amr/params.txt", 32, 1, &[4, 4][..], 0.3),
        ("bbh_amr/m0.4884/params.txt", 48, 2, &[4, 4, 4][..], 0.3),
        ("bbh_amr/m0.6884/params.txt", 48, 2, &[4, 4, 4][..], 0.2128),
    ] {
        let p = read(rel);
        assert_eq!(p.int("N_full").unwrap(), Some(n_full), "{rel}");
        assert_eq!(p.int("max_level").unwrap(), Some(max_level), "{rel}");
        let n = regrid.len();
        assert_eq!(
            p.ints("regrid_interval", n).unwrap().unwrap(),
            regrid,
            "{rel}"
        );
        assert_eq!(p.f64("regrid_threshold").unwrap(), Some(threshold), "{rel}");
        assert_eq!(
            p.ints("lo_boundary", 3).unwrap(),
            Some(vec![1, 1, 2]),
            "{rel}"
        );
        assert_eq!(p.f64("dt_multiplier").unwrap(), Some(0.25), "{rel}");
    }
    let p = read("bbh_amr/m0.6884/params.txt");
    assert_eq!(p.f64("massA").unwrap(), Some(0.6884));
    assert_eq!(p.f64("stop_time").unwrap(), Some(2.0));
    assert_eq!(p.int("amr.plot_int").unwrap(), Some(16));
}

#[test]
fn toml_translation_matches() {
    let pp = read("regression/params_test.txt");
    let toml = match ParmParse::parse_toml(PARAMS_TEST_TOML, Path::new("params_test.toml")) {
        Ok(p) => p,
        Err(e) => panic!("{e}"),
    };
    assert_eq!(
        pp.keys().collect::<Vec<_>>(),
        toml.keys().collect::<Vec<_>>()
    );
    for key in pp.keys() {
        let n = pp.strings(key).unwrap().unwrap().len();
        if let Ok(v) = pp.f64s(key, n) {
            assert_eq!(toml.f64s(key, n).unwrap(), v, "{key}");
        } else {
            assert_eq!(
                toml.strings(key).unwrap(),
                pp.strings(key).unwrap(),
                "{key}"
            );
        }
        // The keys that are integers in TOML are the same integers in the ParmParse file.
        if let Ok(v) = toml.ints(key, n) {
            assert_eq!(pp.ints(key, n).unwrap(), v, "{key}");
        }
        if let Ok(b) = pp.bool(key) {
            assert_eq!(toml.bool(key).unwrap(), b, "{key}");
        }
    }
    assert!(pp.unused().is_empty() && toml.unused().is_empty());
    // The values the regression test is about, from the TOML form.
    assert_eq!(toml.int("N_full").unwrap(), Some(32));
    assert_eq!(toml.f64("L_full").unwrap(), Some(8.0));
    assert_eq!(toml.ints("offsetA", 3).unwrap(), Some(vec![-2, 0, 0]));
    assert_eq!(
        toml.strings("nonzero_asymptotic_vars").unwrap().unwrap(),
        ["chi", "h11", "h22", "h33", "lapse"]
    );
    assert_eq!(toml.ints("lo_boundary", 3).unwrap(), Some(vec![1, 1, 2]));
    assert_eq!(toml.f64("dt_multiplier").unwrap(), Some(0.25));
    assert_eq!(toml.int("amr.plot_int").unwrap(), Some(8));
    assert_eq!(toml.line("amr.plot_int"), Some(41));
}
