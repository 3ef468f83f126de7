//! GRTeclyn's own constraints: every plotfile of shared/data/grteclyn (and, with the `hdf5`
//! feature, the same two-level state as a Chombo HDF5 file) holds the Ham and Mom1..3
//! GRTeclyn computed at output time (metric Ricci tensor). `Call::forward_levels` on the
//! file's CCZ4 variables must reproduce them at every cell whose stencil lies inside the
//! level's data (the others are NaN: near the domain boundary and the level's edges GRTeclyn
//! filled its ghosts by boundary conditions or coarse-fine interpolation), to 1e-12 of the
//! level's max |Ham|.

use std::path::{Path, PathBuf};

use gr_core::ccz4::{self, Ricci};
use gr_core::{plotfile, Hierarchy, LevelOptions};

const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data/grteclyn/");

const PLOTFILES: [&str; 6] = [
    "regression/plt00000",
    "regression/plt00008",
    "regression_amr/plt00008",
    "bbh_amr/m0.4884/plt00016",
    "bbh_amr/m0.4884/plt00032",
    "bbh_amr/m0.6884/plt00032",
];

fn path(rel: &str) -> PathBuf {
    Path::new(DATA).join(rel)
}

/// Computes the constraints of every level of `h` and compares them with its own `Ham`,
/// `Mom1..3`; returns per level (compared cells, cells, worst difference / max |Ham|).
fn compare(h: &Hierarchy, name: &str) -> Vec<(usize, usize, f64)> {
    let levels: Vec<usize> = (0..h.levels.len()).collect();
    let call = ccz4::kernel(Ricci::Metric).call();
    let out = call
        .forward_levels(h, &levels, LevelOptions::default(), name)
        .unwrap();
    assert_eq!(out.outputs.vars, ["Ham", "Mom1", "Mom2", "Mom3"]);
    let theirs = h
        .select(&["Ham", "Mom1", "Mom2", "Mom3"], "the check")
        .unwrap();
    let mut result = Vec::new();
    for (l, (mine, run)) in out.outputs.levels.iter().zip(&out.runs).enumerate() {
        let file = &theirs.levels[l];
        let max_ham = file.patches.iter().fold(0.0_f64, |m, p| {
            p.data
                .index_axis(ndarray::Axis(0), 0)
                .iter()
                .fold(m, |m, v| m.max(v.abs()))
        });
        let (mut compared, mut worst) = (0, 0.0_f64);
        for (pm, pf) in mine.patches.iter().zip(&file.patches) {
            assert_eq!(pm.bx, pf.bx);
            for (a, b) in pm.data.iter().zip(&pf.data) {
                if a.is_nan() {
                    continue;
                }
                compared += 1;
                worst = worst.max((a - b).abs());
            }
        }
        assert_eq!(compared / 4 + run.nan_cells, run.cells, "{name} level {l}");
        result.push((compared / 4, run.cells, worst / max_ham));
    }
    result
}

#[test]
fn constraints_reproduce_grteclyn_on_every_plotfile_level() {
    for rel in PLOTFILES {
        let h = plotfile::read(&path(rel)).unwrap();
        for (l, (compared, cells, rel_err)) in compare(&h, rel).into_iter().enumerate() {
            eprintln!(
                "{rel} level {l}: {compared} of {cells} cells compared, max |diff| = {rel_err:.1e} of max |Ham|"
            );
            assert!(
                compared * 4 > cells,
                "{rel} level {l}: too few cells compared"
            );
            assert!(rel_err <= 1e-12, "{rel} level {l}: {rel_err:e}");
        }
    }
}

#[cfg(feature = "hdf5")]
#[test]
fn constraints_reproduce_grteclyn_on_the_hdf5_file_and_write_back_as_hdf5() {
    use gr_core::chombo;
    let file = path("chombo_hdf5/binarybh_amr_plt00008.h5");
    let (h, _) = chombo::read(&file).unwrap();
    assert_eq!(h.levels.len(), 2);
    for (l, (compared, cells, rel_err)) in compare(&h, "binarybh_amr_plt00008.h5")
        .into_iter()
        .enumerate()
    {
        eprintln!("hdf5 level {l}: {compared} of {cells} cells, {rel_err:.1e} of max |Ham|");
        assert!(compared * 4 > cells);
        assert!(rel_err <= 1e-12, "level {l}: {rel_err:e}");
    }
    // The outputs written as HDF5 and read back: bit-identical (NaN included).
    let out = ccz4::kernel(Ricci::Metric)
        .call()
        .forward_levels(&h, &[0, 1], LevelOptions::default(), "h5")
        .unwrap()
        .outputs;
    let tmp = std::env::temp_dir().join(format!("gr-constraints-{}.h5", std::process::id()));
    chombo::write(&tmp, &out, &chombo::Meta::new(&out)).unwrap();
    let (back, _) = chombo::read(&tmp).unwrap();
    std::fs::remove_file(&tmp).unwrap();
    assert_eq!(back.vars, out.vars);
    for (a, b) in back.levels.iter().zip(&out.levels) {
        for (pa, pb) in a.patches.iter().zip(&b.patches) {
            assert_eq!(pa.bx, pb.bx);
            assert!(pa
                .data
                .iter()
                .zip(&pb.data)
                .all(|(x, y)| x.to_bits() == y.to_bits()));
        }
    }
}

#[test]
fn a_bad_cell_is_named_by_level_patch_and_cell() {
    let mut h = plotfile::read(&path("regression_amr/plt00008")).unwrap();
    let chi = h.var_index("chi").unwrap();
    let patch = &mut h.levels[1].patches[3];
    let cell = [patch.bx.lo[0] + 4, patch.bx.lo[1] + 5, patch.bx.lo[2] + 6];
    patch.data[(chi, 4, 5, 6)] = -1.0;
    let e = ccz4::kernel(Ricci::Metric)
        .call()
        .forward_levels(&h, &[0, 1], LevelOptions::default(), "plt00008")
        .unwrap_err()
        .to_string();
    let at = format!("({}, {}, {})", cell[0], cell[1], cell[2]);
    assert!(
        e.contains("plt00008: level 1") && e.contains("in box 3") && e.contains(&at),
        "{e}"
    );
}
