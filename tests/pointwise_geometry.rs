//! Pointwise oracle: the built-in Christoffels and Ricci tensors of the DSL against the
//! CAS-generated values of GRChombo's `CCZ4GeometryUnitTests` (`../shared/data/pointwise/`).

use gr::core::PointKernel;
use serde_json::Value;

gr::constraint! {
    /// Every built-in of the conformal decomposition as an output, plus the Z terms of
    /// GRChombo's `compute_ricci_Z` written in the DSL.
    pub struct Geometry;
    fields { chi (conformal_factor), h_ij (symmetric, metric), Gamma^i, Zc^i }
    let rz_ij = ricci(Gamma)_ij + Zc^k (h_ik d_j chi + h_jk d_i chi - h_ij d_k chi) / chi;
    hinv^ij = h^ij;
    C^k_ij = chris^k_ij;
    Gt^k = chris_contracted^k;
    RZ_ij = rz_ij;
    RZs = chi h^ij rz_ij;
    Rev_ij = ricci(Gamma)_ij;
    Revs = ricci_scalar(Gamma);
    Rm_ij = ricci(metric)_ij;
    Rms = ricci_scalar(metric);
}

fn data() -> Value {
    let p = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../shared/data/pointwise/ricci_values.json"
    );
    serde_json::from_str(&std::fs::read_to_string(p).expect("read ricci_values.json")).unwrap()
}

fn at(v: &Value, idx: &[usize]) -> f64 {
    idx.iter().fold(v, |v, &i| &v[i]).as_f64().expect("number")
}

/// (field stem, index values) of a component name such as `h12` or `Gamma3`.
fn split(name: &str) -> (&str, Vec<usize>) {
    let stem = name.trim_end_matches(|c: char| c.is_ascii_digit());
    let idx = name[stem.len()..]
        .bytes()
        .map(|b| (b - b'1') as usize)
        .collect();
    (stem, idx)
}

/// Evaluates the Geometry kernel at the test point; returns its outputs by name.
fn evaluate() -> (Value, Vec<(String, f64)>) {
    let d = data();
    let inp = &d["inputs"];
    let info = Geometry::INFO;
    fn key(stem: &str) -> &str {
        match stem {
            "Zc" => "Z_over_chi",
            s => s,
        }
    }
    let u: Vec<f64> = info
        .inputs
        .iter()
        .map(|n| {
            let (s, i) = split(n);
            at(&inp[key(s)], &i)
        })
        .collect();
    let d1: Vec<f64> = info
        .d1
        .iter()
        .map(|s| {
            let (stem, mut i) = split(info.inputs[s.input]);
            i.push(s.axis);
            at(&inp[format!("d1_{stem}")], &i)
        })
        .collect();
    let d2: Vec<f64> = info
        .d2
        .iter()
        .map(|s| {
            let (stem, mut i) = split(info.inputs[s.input]);
            i.extend([s.a, s.b]);
            at(&inp[format!("d2_{stem}")], &i)
        })
        .collect();
    let mut out = vec![0.0; info.outputs.len()];
    Geometry::forward(&u, &d1, &d2, &[], &mut out);
    let named = info
        .outputs
        .iter()
        .map(|s| s.to_string())
        .zip(out)
        .collect();
    (d, named)
}

/// max |ours − expected| / max |expected| over the components of one output tensor.
fn rel_err(out: &[(String, f64)], stem: &str, expected: &Value) -> f64 {
    let mut num: f64 = 0.0;
    let mut den: f64 = 0.0;
    let mut n = 0;
    for (name, v) in out {
        let (s, i) = split(name);
        if s != stem {
            continue;
        }
        let e = at(expected, &i);
        num = num.max((v - e).abs());
        den = den.max(e.abs());
        n += 1;
    }
    assert!(n > 0, "no output {stem}");
    num / den
}

#[test]
fn inverse_metric_and_christoffels_match_cas() {
    let (d, out) = evaluate();
    let e = &d["expected"];
    for (stem, key) in [
        ("hinv", "h_UU"),
        ("C", "chris_ULL"),
        ("Gt", "chris_contracted"),
    ] {
        let r = rel_err(&out, stem, &e[key]);
        assert!(r < 1e-12, "{key}: relative error {r:e}");
    }
}

#[test]
fn ricci_with_z_terms_matches_cas() {
    let (d, out) = evaluate();
    let e = &d["expected"];
    let r = rel_err(&out, "RZ", &e["ricciZ_LL"]);
    assert!(r < 1e-12, "ricciZ_LL: relative error {r:e}");
    let s = out.iter().find(|(n, _)| n == "RZs").unwrap().1;
    let want = e["ricciZ_scalar"].as_f64().unwrap();
    assert!(
        ((s - want) / want).abs() < 1e-12,
        "ricciZ_scalar {s} vs {want}"
    );
}

#[test]
fn both_ricci_variants_match_the_40_digit_transcription() {
    let (d, out) = evaluate();
    let e = &d["derived_not_from_cas"];
    for (stem, key, sstem, skey) in [
        ("Rev", "ricci_Z0_LL", "Revs", "ricci_Z0_scalar"),
        ("Rm", "ricci_metric_LL", "Rms", "ricci_metric_scalar"),
    ] {
        let r = rel_err(&out, stem, &e[key]);
        assert!(r < 1e-12, "{key}: relative error {r:e}");
        let s = out.iter().find(|(n, _)| n == sstem).unwrap().1;
        let want = e[skey].as_f64().unwrap();
        assert!(((s - want) / want).abs() < 1e-12, "{skey}: {s} vs {want}");
    }
}

gr::constraint! {
    /// Output names that share a prefix are distinct outputs (`Ham`, `H1..3`).
    pub struct PrefixOutputs;
    fields { K }
    Ham = K;
    H_i = d_i K;
}

#[test]
fn outputs_sharing_a_prefix_are_allowed() {
    assert_eq!(PrefixOutputs::INFO.outputs, ["Ham", "H1", "H2", "H3"]);
}
