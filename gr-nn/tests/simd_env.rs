//! `GR_SIMD` forces the backend of `ConvBackend::Auto`. One test in its own binary: it sets
//! the variable, which every `Auto` convolution of the process reads.

mod common;

use common::random;
use gr_core::tape::Tape;
use gr_nn::conv::SIMD_ENV;
use gr_nn::{Conv3d, ConvBackend, NnError, Padding};

/// What an `Auto` convolution of a small input gives with `GR_SIMD` at `value`: the backend
/// `resolve` reports and the result of applying it.
fn with_env(value: &str) -> (gr_nn::Result<ConvBackend>, gr_nn::Result<()>) {
    std::env::set_var(SIMD_ENV, value);
    let conv = Conv3d::new(2, 3, 3, Padding::Same, true).unwrap();
    let mut tape = Tape::new();
    let x = tape.constant(random(&[1, 2, 4, 3, 5], 1)).unwrap();
    let w = tape.constant(random(&conv.weight_shape(), 2)).unwrap();
    let b = tape.constant(random(&[3], 3)).unwrap();
    let applied = conv.apply(&mut tape, x, w, Some(b)).map(|_| ());
    (ConvBackend::Auto.resolve(), applied)
}

#[test]
fn gr_simd_forces_the_backend_of_auto_and_bad_values_are_errors() {
    std::env::remove_var(SIMD_ENV);
    assert_eq!(ConvBackend::from_env().unwrap(), None);
    let best = ConvBackend::Auto.resolve().unwrap();
    assert_ne!(best, ConvBackend::Auto);
    let (resolved, applied) = with_env("");
    assert_eq!(resolved.unwrap(), best, "an empty GR_SIMD is unset");
    applied.unwrap();

    for backend in [
        ConvBackend::Portable,
        ConvBackend::Avx2,
        ConvBackend::Avx512,
    ] {
        let (resolved, applied) = with_env(backend.name());
        assert_eq!(ConvBackend::from_env().unwrap(), Some(backend));
        match backend.resolve() {
            Ok(here) => {
                assert_eq!(resolved.unwrap(), here);
                applied.unwrap();
            }
            Err(_) => {
                // Forced onto a backend this CPU lacks: a typed error from `resolve` and from
                // the layer, saying that GR_SIMD asked for it.
                for e in [resolved.unwrap_err(), applied.unwrap_err()] {
                    assert!(
                        matches!(e, NnError::BackendUnavailable { backend: b, .. } if b == backend),
                        "{e}"
                    );
                    let text = e.to_string();
                    assert!(
                        text.contains(&format!("GR_SIMD={}", backend.name())),
                        "{text}"
                    );
                }
            }
        }
    }

    // Parsed as gr-core parses it for its kernels: case and surrounding spaces do not matter.
    for (alias, backend) in [
        ("AVX2", ConvBackend::Avx2),
        (" portable ", ConvBackend::Portable),
    ] {
        std::env::set_var(SIMD_ENV, alias);
        assert_eq!(ConvBackend::from_env().unwrap(), Some(backend));
    }
    for bad in ["sse", "auto", "avx3"] {
        let (resolved, applied) = with_env(bad);
        for e in [
            ConvBackend::from_env().unwrap_err(),
            resolved.unwrap_err(),
            applied.unwrap_err(),
        ] {
            assert!(matches!(e, NnError::InvalidParameter { .. }), "{bad}: {e}");
            let text = e.to_string();
            assert!(
                text.contains("GR_SIMD") && text.contains("avx512, avx2, portable"),
                "{bad}: {text}"
            );
        }
    }
    // An explicit backend does not read GR_SIMD.
    assert_eq!(
        ConvBackend::Portable.resolve().unwrap(),
        ConvBackend::Portable
    );
    std::env::remove_var(SIMD_ENV);
}
