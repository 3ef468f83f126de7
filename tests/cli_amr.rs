//! The `gr` binary on real simulation output: `gr constraints` on GRTeclyn plotfiles and the
//! Chombo HDF5 file (the file's own Ham and Mom1..3 reproduced, the outputs written as a
//! plotfile and as HDF5 and read back), `gr loss` per level, `gr convert` round trips
//! (plotfile → HDF5 → plotfile and .dat → plotfile → .dat bit-identical), `--var`, and the
//! errors on broken files.

use std::fs;
use std::path::{Path, PathBuf};

use gr_core::{chombo, grtl, plotfile, Hierarchy};

#[path = "common/cli.rs"]
mod cli_support;
use cli_support::*;

fn grteclyn(rel: &str) -> PathBuf {
    data_dir().join("grteclyn").join(rel)
}

/// The per-component agreement of the line `level L: max |ours - the file's own| ...`.
fn agreement(out: &str, level: usize) -> [f64; 4] {
    let line = out
        .lines()
        .find(|l| l.starts_with(&format!("level {level}: max |ours")))
        .unwrap_or_else(|| panic!("no agreement line for level {level} in\n{out}"));
    let v: Vec<f64> = line
        .split(", ")
        .map(|p| p.split_whitespace().last().unwrap().parse().unwrap())
        .collect();
    [v[0], v[1], v[2], v[3]]
}

/// Every value of two hierarchies bit-identical (NaN included), and the same geometry.
fn assert_same(a: &Hierarchy, b: &Hierarchy) {
    assert_eq!(a.vars, b.vars);
    assert_eq!(a.levels.len(), b.levels.len());
    for (la, lb) in a.levels.iter().zip(&b.levels) {
        assert_eq!((la.dx, la.domain), (lb.dx, lb.domain));
        assert_eq!(la.patches.len(), lb.patches.len());
        for (pa, pb) in la.patches.iter().zip(&lb.patches) {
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
fn constraints_of_a_plotfile_agree_with_grteclyn_and_are_written_as_plotfile_and_hdf5() {
    let dir = scratch("constraints");
    let input = grteclyn("regression_amr/plt00008");
    let out_plt = dir.join("plt_constraints");
    let o = gr(&["constraints", s(&input), "-o", s(&out_plt)]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = stdout(&o);
    for l in 0..2 {
        for (c, a) in agreement(&text, l).into_iter().enumerate() {
            assert!(a <= 1e-12, "level {l} component {c}: {a:e}\n{text}");
        }
    }
    let written = plotfile::read(&out_plt).unwrap();
    assert_eq!(written.vars, ["Ham", "Mom1", "Mom2", "Mom3"]);
    let source = plotfile::read(&input).unwrap();
    assert_eq!(written.levels.len(), 2);
    for (w, s) in written.levels.iter().zip(&source.levels) {
        assert_eq!((w.dx, w.domain), (s.dx, s.domain));
        let boxes = |l: &gr_core::Level| l.patches.iter().map(|p| p.bx).collect::<Vec<_>>();
        assert_eq!(boxes(w), boxes(s));
    }
    // The same as HDF5: the values of the plotfile, bit for bit.
    let out_h5 = dir.join("constraints.h5");
    let o = gr(&["constraints", s(&input), "-o", s(&out_h5)]);
    assert!(o.status.success(), "{}", stderr(&o));
    let (h5, _) = chombo::read(&out_h5).unwrap();
    assert_same(&h5, &written);
    // One level only.
    let o = gr(&["constraints", s(&input), "--level", "1"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = stdout(&o);
    assert!(
        text.contains("1 level(s)") && agreement(&text, 1)[0] <= 1e-12,
        "{text}"
    );
    assert!(!text.contains("level 0:"), "{text}");
}

#[test]
fn constraints_of_the_hdf5_file_agree_with_grteclyn() {
    let input = grteclyn("chombo_hdf5/binarybh_amr_plt00008.h5");
    let o = gr(&["constraints", s(&input)]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = stdout(&o);
    for l in 0..2 {
        assert!(agreement(&text, l).iter().all(|&a| a <= 1e-12), "{text}");
    }
}

#[test]
fn loss_per_level_uses_the_boxes_inside_the_data() {
    let input = grteclyn("bbh_amr/m0.4884/plt00032");
    let o = gr(&["loss", s(&input), "--box-size", "8"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = stdout(&o);
    let rows: Vec<&str> = text
        .lines()
        .filter(|l| l.trim_start().starts_with(char::is_numeric))
        .collect();
    assert_eq!(rows.len(), 3, "{text}");
    for r in rows {
        let w: Vec<&str> = r.split_whitespace().collect();
        // level, dx, "U of T", L, mean(H^2), mean(M^2)
        let (used, total): (usize, usize) = (w[2].parse().unwrap(), w[4].parse().unwrap());
        assert!(used > 0 && used < total, "{r}");
        let (l, h2, m2): (f64, f64, f64) = (
            w[5].parse().unwrap(),
            w[6].parse().unwrap(),
            w[7].parse().unwrap(),
        );
        assert!(((h2 + m2) - l).abs() <= 1e-12 * l, "{r}");
    }
    let o = gr(&["loss", s(&input), "--grad-out", "g.npy"]);
    assert_failure(&o, &["--grad-out", "GRTL box files"]);
}

#[test]
fn convert_round_trips_are_bit_identical() {
    let dir = scratch("convert");
    let input = grteclyn("regression_amr/plt00008");
    let h5 = dir.join("state.h5");
    let back = dir.join("back");
    for (a, b) in [(&input, &h5), (&h5, &back)] {
        let o = gr(&["convert", s(a), s(b)]);
        assert!(o.status.success(), "{}", stderr(&o));
    }
    assert_same(
        &plotfile::read(&back).unwrap(),
        &plotfile::read(&input).unwrap(),
    );

    // .dat → plotfile → .dat.
    let dat = random_state();
    let plt = dir.join("random_plt");
    let dat2 = dir.join("random.dat");
    let o = gr(&["convert", s(&dat), s(&plt), "--dx", "0.0625"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = gr(&["convert", s(&plt), s(&dat2)]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(fs::read(&dat).unwrap(), fs::read(&dat2).unwrap());
    let b = grtl::read(&dat2, 16).unwrap();
    assert_eq!(b.n_boxes(), 2);
}

#[test]
fn variables_under_other_names_and_broken_files() {
    let dir = scratch("broken");
    let input = grteclyn("regression/plt00008");
    // A copy whose lapse is called alpha: read with --var alpha=lapse.
    let copy = dir.join("renamed");
    copy_dir(&input, &copy);
    let header = copy.join("Header");
    let text = fs::read_to_string(&header).unwrap();
    fs::write(&header, text.replacen("\nchi\n", "\nconformal_factor\n", 1)).unwrap();
    let o = gr(&["constraints", s(&copy)]);
    assert_failure(&o, &["chi", "renamed"]);
    let o = gr(&["constraints", s(&copy), "--var", "conformal_factor=chi"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = gr(&["constraints", s(&copy), "--var", "nothing=chi"]);
    assert_failure(&o, &["nothing"]);

    // A missing level folder.
    let amr = dir.join("amr");
    copy_dir(&grteclyn("regression_amr/plt00008"), &amr);
    fs::remove_dir_all(amr.join("Level_1")).unwrap();
    let o = gr(&["constraints", s(&amr)]);
    assert_failure(&o, &["Level_1", "level 1"]);

    // A truncated FAB: the error names the file, level and box.
    let cut = dir.join("cut");
    copy_dir(&input, &cut);
    let fab = cut.join("Level_0/Cell_D_00000");
    let len = fs::metadata(&fab).unwrap().len();
    fs::OpenOptions::new()
        .write(true)
        .open(&fab)
        .unwrap()
        .set_len(len - 1000)
        .unwrap();
    let o = gr(&["constraints", s(&cut)]);
    assert_failure(&o, &["Cell_D_00000", "level 0", "box", "truncated"]);

    // A level that does not exist, and --dx with a plotfile.
    let o = gr(&["constraints", s(&input), "--level", "3"]);
    assert_failure(&o, &["--level 3"]);
    let o = gr(&["constraints", s(&input), "--dx", "0.1"]);
    assert_failure(&o, &["--dx"]);
}

/// Copies a plotfile folder (two levels deep).
fn copy_dir(from: &Path, to: &Path) {
    fs::create_dir_all(to).unwrap();
    for e in fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let target = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &target);
        } else {
            fs::copy(e.path(), &target).unwrap();
        }
    }
}
