//! AMReX plotfiles: every plotfile GRTeclyn wrote in `shared/data/grteclyn` reads with the
//! geometry its run had, its values agree with the min and max AMReX recorded in `Cell_H` and
//! with a decode written here, a read → write → read round trip is bit-identical, hand-made
//! `f32` and big-endian FABs read, and broken copies give errors naming file, level and box.

use std::fs;
use std::path::{Path, PathBuf};
use std::time::Instant;

use gr_core::plotfile::{self, CellHeader};
use gr_core::{Centering, GrError, Hierarchy, IndexBox, Level, Patch};

/// The GRTeclyn data folder.
fn data(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data/grteclyn")
        .join(rel)
}

/// What a plotfile of the shared data holds.
struct Expected {
    /// The folder, relative to `shared/data/grteclyn`.
    rel: &'static str,
    time: f64,
    /// The step of each level.
    steps: &'static [u64],
    /// The number of boxes of each level.
    boxes: &'static [usize],
    /// The high corner of the domain of level 0.
    hi0: [i64; 3],
    prob_hi: [f64; 3],
}

const REGRESSION: ([i64; 3], [f64; 3]) = ([31, 31, 15], [8.0, 8.0, 4.0]);
const BBH: ([i64; 3], [f64; 3]) = ([47, 47, 23], [12.0, 12.0, 6.0]);

const PLOTFILES: [Expected; 6] = [
    Expected {
        rel: "regression/plt00000",
        time: 0.0,
        steps: &[0],
        boxes: &[4],
        hi0: REGRESSION.0,
        prob_hi: REGRESSION.1,
    },
    Expected {
        rel: "regression/plt00008",
        time: 0.5,
        steps: &[8],
        boxes: &[4],
        hi0: REGRESSION.0,
        prob_hi: REGRESSION.1,
    },
    Expected {
        rel: "regression_amr/plt00008",
        time: 0.5,
        steps: &[8, 16],
        boxes: &[4, 9],
        hi0: REGRESSION.0,
        prob_hi: REGRESSION.1,
    },
    Expected {
        rel: "bbh_amr/m0.4884/plt00016",
        time: 1.0,
        steps: &[16, 32, 64],
        boxes: &[4, 6, 8],
        hi0: BBH.0,
        prob_hi: BBH.1,
    },
    Expected {
        rel: "bbh_amr/m0.4884/plt00032",
        time: 2.0,
        steps: &[32, 64, 128],
        boxes: &[4, 6, 4],
        hi0: BBH.0,
        prob_hi: BBH.1,
    },
    Expected {
        rel: "bbh_amr/m0.6884/plt00032",
        time: 2.0,
        steps: &[32, 64, 128],
        boxes: &[4, 6, 8],
        hi0: BBH.0,
        prob_hi: BBH.1,
    },
];

/// A fresh folder under the system's temporary folder, removed when dropped.
struct TempDir(PathBuf);

impl TempDir {
    fn new(name: &str) -> Self {
        let p = std::env::temp_dir().join(format!("gr-plotfile-{}-{name}", std::process::id()));
        let _ = fs::remove_dir_all(&p);
        fs::create_dir_all(&p).unwrap();
        TempDir(p)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = fs::remove_dir_all(&self.0);
    }
}

/// Copies a folder tree (files made writable).
fn copy_dir(from: &Path, to: &Path) {
    fs::create_dir_all(to).unwrap();
    for e in fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let dst = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &dst);
        } else {
            fs::copy(e.path(), &dst).unwrap();
            let mut perm = fs::metadata(&dst).unwrap().permissions();
            #[allow(clippy::permissions_set_readonly_false)]
            perm.set_readonly(false);
            fs::set_permissions(&dst, perm).unwrap();
        }
    }
}

fn cell_h(dir: &Path, l: usize) -> CellHeader {
    let text = fs::read_to_string(dir.join(format!("Level_{l}/Cell_H"))).unwrap();
    plotfile::parse_cell_h(&text).unwrap()
}

/// Every value of `a` and `b` has the same bits, and the metadata agree.
fn assert_identical(a: &Hierarchy, b: &Hierarchy) {
    assert_eq!(a.vars, b.vars);
    assert_eq!(a.time.to_bits(), b.time.to_bits());
    assert_eq!(a.prob_lo.map(f64::to_bits), b.prob_lo.map(f64::to_bits));
    assert_eq!(a.prob_hi.map(f64::to_bits), b.prob_hi.map(f64::to_bits));
    assert_eq!(a.centering, b.centering);
    assert_eq!(a.ref_ratios, b.ref_ratios);
    assert_eq!(a.levels.len(), b.levels.len());
    for (la, lb) in a.levels.iter().zip(&b.levels) {
        assert_eq!(la.dx.to_bits(), lb.dx.to_bits());
        assert_eq!((la.domain, la.step), (lb.domain, lb.step));
        assert_eq!(la.patches.len(), lb.patches.len());
        for (pa, pb) in la.patches.iter().zip(&lb.patches) {
            assert_eq!(pa.bx, pb.bx);
            assert_eq!(pa.data.shape(), pb.data.shape());
            assert!(pa
                .data
                .iter()
                .zip(pb.data.iter())
                .all(|(x, y)| x.to_bits() == y.to_bits()));
        }
    }
}

#[test]
fn every_grteclyn_plotfile_reads_with_its_geometry() {
    for Expected {
        rel,
        time,
        steps,
        boxes: nboxes,
        hi0,
        prob_hi,
    } in PLOTFILES
    {
        let h = plotfile::read(&data(rel)).unwrap_or_else(|e| panic!("{rel}: {e}"));
        h.check().unwrap();
        assert_eq!(h.vars.len(), 31, "{rel}");
        assert_eq!(&h.vars[..2], ["chi", "h11"]);
        assert_eq!(h.vars[18], "lapse");
        assert_eq!(
            &h.vars[25..],
            ["Ham", "Mom1", "Mom2", "Mom3", "Weyl4_Re", "Weyl4_Im"]
        );
        assert_eq!(h.time, time, "{rel}");
        assert_eq!((h.prob_lo, h.prob_hi), ([0.0; 3], prob_hi), "{rel}");
        assert_eq!(h.centering, Centering::Cell);
        assert_eq!(h.ref_ratios, vec![2; steps.len() - 1], "{rel}");
        assert_eq!(h.levels.len(), steps.len(), "{rel}");
        for (l, level) in h.levels.iter().enumerate() {
            assert_eq!(level.dx, 0.25 / f64::from(1 << l), "{rel} level {l}");
            assert_eq!(level.step, steps[l], "{rel} level {l}");
            assert_eq!(level.patches.len(), nboxes[l], "{rel} level {l}");
            let hi = hi0.map(|x| (x + 1) * (1 << l) - 1);
            assert_eq!(level.domain, IndexBox::new([0; 3], hi).unwrap());
            // The domain is [prob_lo, prob_hi] at every level.
            assert_eq!(h.position(l, hi)[0] + level.dx / 2.0, prob_hi[0]);
            assert!(level
                .patches
                .iter()
                .all(|p| level.domain.contains_box(&p.bx)));
        }
        // Level 0 tiles its domain.
        assert_eq!(h.levels[0].n_points(), h.levels[0].domain.n_points());
        let chi = h.var_index("chi").unwrap();
        let lapse = h.var_index("lapse").unwrap();
        for level in &h.levels {
            for p in &level.patches {
                assert!(p.data.iter().all(|v| v.is_finite()), "{rel}");
                let c = p.data.index_axis(ndarray::Axis(0), chi);
                assert!(c.iter().all(|&x| x > 0.0 && x <= 1.0 + 1e-6), "{rel}: chi");
                let a = p.data.index_axis(ndarray::Axis(0), lapse);
                assert!(
                    a.iter().all(|&x| x > 0.0 && x <= 1.0 + 1e-6),
                    "{rel}: lapse"
                );
            }
        }
    }
    // The regression_amr level 1 covers 20480 cells (its README).
    let h = plotfile::read(&data("regression_amr/plt00008")).unwrap();
    assert_eq!(h.levels[1].n_points(), 20480);
}

#[test]
fn values_agree_with_the_min_and_max_amrex_recorded() {
    for Expected { rel, .. } in PLOTFILES {
        let dir = data(rel);
        let h = plotfile::read(&dir).unwrap();
        for (l, level) in h.levels.iter().enumerate() {
            let ch = cell_h(&dir, l);
            assert_eq!(ch.ncomp, 31);
            assert_eq!(ch.nghost, [0; 3]);
            assert_eq!(ch.min.len(), level.patches.len());
            for (b, p) in level.patches.iter().enumerate() {
                assert_eq!(p.bx, ch.boxes[b]);
                for c in 0..31 {
                    let v = p.data.index_axis(ndarray::Axis(0), c);
                    let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
                    let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                    assert_eq!(
                        (lo, hi),
                        (ch.min[b][c], ch.max[b][c]),
                        "{rel} level {l} box {b} {}",
                        h.vars[c]
                    );
                }
            }
        }
    }
}

/// The value of component `c` at `p` decoded from the FAB bytes directly: the header line,
/// then `f64` little-endian, component-major, x fastest.
fn decode_by_hand(dir: &Path, l: usize, b: usize, c: usize, p: [i64; 3]) -> f64 {
    let ch = cell_h(dir, l);
    let fod = &ch.fabs[b];
    let bytes = fs::read(dir.join(format!("Level_{l}")).join(&fod.file)).unwrap();
    let fab = &bytes[fod.offset as usize..];
    let start = fab.iter().position(|&x| x == b'\n').unwrap() + 1;
    let line = std::str::from_utf8(&fab[..start]).unwrap();
    assert!(line.contains("(8, (8 7 6 5 4 3 2 1))"), "{line}");
    let bx = ch.boxes[b];
    let [nx, ny, nz] = bx.shape();
    let [i, j, k] = std::array::from_fn(|d| (p[d] - bx.lo[d]) as usize);
    let at = start + 8 * (((c * nz + k) * ny + j) * nx + i);
    f64::from_le_bytes(fab[at..at + 8].try_into().unwrap())
}

#[test]
fn values_agree_with_a_decode_by_hand() {
    let dir = data("bbh_amr/m0.4884/plt00032");
    let h = plotfile::read(&dir).unwrap();
    let mut seed = 12345_u64;
    let mut next = |n: usize| {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (seed >> 33) as usize % n
    };
    for l in 0..3 {
        for _ in 0..40 {
            let b = next(h.levels[l].patches.len());
            let p = &h.levels[l].patches[b];
            let s = p.bx.shape();
            let pt = std::array::from_fn(|d| p.bx.lo[d] + next(s[d]) as i64);
            let c = next(31);
            let want = decode_by_hand(&dir, l, b, c, pt);
            assert_eq!(p.get(c, pt).unwrap().to_bits(), want.to_bits());
            assert_eq!(h.levels[l].get(c, pt), Some(want));
        }
    }
}

#[test]
fn read_write_read_is_bit_identical() {
    let tmp = TempDir::new("roundtrip");
    for Expected { rel, .. } in PLOTFILES {
        let src = data(rel);
        let a = plotfile::read(&src).unwrap();
        let out = tmp.0.join(rel.replace('/', "_"));
        plotfile::write(&out, &a).unwrap();
        let b = plotfile::read(&out).unwrap();
        assert_identical(&a, &b);
        assert_eq!(a, b);
        // The Header is the one AMReX wrote, byte for byte.
        assert_eq!(
            fs::read_to_string(out.join("Header")).unwrap(),
            fs::read_to_string(src.join("Header")).unwrap(),
            "{rel}"
        );
        for l in 0..a.levels.len() {
            let (x, y) = (cell_h(&src, l), cell_h(&out, l));
            assert_eq!((x.ncomp, x.nghost, &x.boxes), (y.ncomp, y.nghost, &y.boxes));
            let bits = |t: &Vec<Vec<f64>>| -> Vec<u64> {
                t.iter().flatten().map(|v| v.to_bits()).collect()
            };
            assert_eq!(bits(&x.min), bits(&y.min), "{rel} level {l}");
            assert_eq!(bits(&x.max), bits(&y.max), "{rel} level {l}");
            // The FAB header lines are AMReX's too.
            let first = |dir: &Path, ch: &CellHeader| {
                let f = &ch.fabs[0];
                let bytes = fs::read(dir.join(format!("Level_{l}")).join(&f.file)).unwrap();
                let fab = &bytes[f.offset as usize..];
                let n = fab.iter().position(|&c| c == b'\n').unwrap();
                String::from_utf8(fab[..n].to_vec()).unwrap()
            };
            assert_eq!(first(&src, &x), first(&out, &y));
        }
    }
    // No temporary folders are left beside the plotfiles.
    let left: Vec<_> = fs::read_dir(&tmp.0)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.'))
        .collect();
    assert!(left.is_empty(), "{left:?}");
}

#[test]
fn a_subset_of_levels_reads() {
    let dir = data("bbh_amr/m0.4884/plt00032");
    let all = plotfile::read(&dir).unwrap();
    let some = plotfile::read_levels(&dir, &[0, 2]).unwrap();
    assert_eq!(some.ref_ratios, vec![4]);
    assert_eq!(
        some.levels,
        vec![all.levels[0].clone(), all.levels[2].clone()]
    );
    let fine = plotfile::read_levels(&dir, &[2]).unwrap();
    assert!(fine.ref_ratios.is_empty());
    assert_eq!(fine.levels[0], all.levels[2]);
    for bad in [&[][..], &[1, 1], &[2, 1], &[3]] {
        let e = plotfile::read_levels(&dir, bad).unwrap_err();
        assert!(
            matches!(e, GrError::InvalidParameter { .. }),
            "{bad:?}: {e}"
        );
    }
    let h = plotfile::read_header(&dir).unwrap();
    assert_eq!(h.levels[2].boxes.len(), 4);
    assert_eq!(h.levels[1].cell_path, "Level_1/Cell");
}

/// The patches that meet some index boxes read alone, equal to those of the whole file; a
/// grid's boxes taken from them equal those taken from the whole level, and boxes they do
/// not cover are an error naming a cell of them.
#[test]
fn the_patches_covering_some_boxes_read_alone() {
    use gr_core::evolve::UniformGrid;
    let dir = data("bbh_amr/m0.4884/plt00032");
    let all = plotfile::read_levels(&dir, &[0]).unwrap();
    let level = &all.levels[0];
    assert!(level.patches.len() > 2, "{}", level.patches.len());
    let meets = |cover: &[IndexBox]| -> Vec<Patch> {
        level
            .patches
            .iter()
            .filter(|p| cover.iter().any(|c| c.intersect(&p.bx).is_some()))
            .cloned()
            .collect()
    };
    // One cell of the first patch, a box across its high corner, two patches, a box outside
    // the domain.
    let (first, second) = (level.patches[0].bx, level.patches[1].bx);
    let covers = [
        vec![IndexBox::new(first.lo, first.lo).unwrap()],
        vec![IndexBox::new(first.hi, first.hi.map(|v| v + 1)).unwrap()],
        vec![first, second],
        vec![IndexBox::new([-10; 3], [-5; 3]).unwrap()],
    ];
    for cover in &covers {
        let part = plotfile::read_levels_covering(&dir, &[0], cover).unwrap();
        assert_eq!(part.levels[0].patches, meets(cover), "{cover:?}");
        assert_eq!((part.time, part.levels[0].dx), (all.time, level.dx));
    }
    assert!(plotfile::read_levels_covering(&dir, &[0], &covers[3])
        .unwrap()
        .levels[0]
        .patches
        .is_empty());

    // The boxes of a grid on level 0, a part of them from the patches that meet them.
    let cells = level.domain.hi.map(|h| h as usize + 1);
    let grid = UniformGrid::new(cells, level.dx, all.prob_lo, 8).unwrap();
    let n = grid.n_boxes();
    let whole = grid.boxes_from_level(&all, 0, 3, &["chi", "K"]).unwrap();
    let range = n / 3..n / 3 + 5;
    let cover: Vec<IndexBox> = range.clone().map(|b| grid.index_box(b)).collect();
    let part = plotfile::read_levels_covering(&dir, &[0], &cover).unwrap();
    assert!(part.levels[0].patches.len() < level.patches.len());
    let some = grid
        .boxes_from_level_in(&part, 0, 3, &["chi", "K"], range.clone())
        .unwrap();
    assert_eq!(some, whole.boxes_in(range));
    let far = (0..n)
        .find(|&b| {
            let bx = grid.index_box(b);
            part.levels[0]
                .patches
                .iter()
                .all(|p| p.bx.intersect(&bx).is_none())
        })
        .unwrap();
    let e = grid
        .boxes_from_level_in(&part, 0, 3, &["chi", "K"], far..far + 1)
        .unwrap_err()
        .to_string();
    let lo = grid.box_lo(far);
    let cell = format!("no patch holds cell ({}, {}, {})", lo[0], lo[1], lo[2]);
    assert!(e.contains(&cell), "{e}");
}

/// Writes by hand a one-level plotfile of 2 variables on 2 boxes whose FABs are in `format`
/// (`(bytes, little_endian)`) with ghost width `g`; value `c·1000 + i + 10 j + 100 k + 0.5` at
/// index (i, j, k) of variable `c` (exact in `f32`), ghosts `-1`.
fn hand_made(dir: &Path, bytes: usize, little: bool, g: i64) -> Vec<IndexBox> {
    let boxes = [
        IndexBox::new([0, 0, 0], [3, 2, 1]).unwrap(),
        IndexBox::new([4, 0, 0], [7, 2, 1]).unwrap(),
    ];
    fs::create_dir_all(dir.join("Level_0")).unwrap();
    let header =
        "HyperCLaw-V1.1\n2\nu\nv\n3\n0.25\n0\n0 0 0 \n4 1.5 1 \n\n((0,0,0) (7,2,1) (0,0,0)) \n3 \n\
         0.5 0.5 0.5 \n0\n0\n0 2 0.25\n3\n0 2\n0 1.5\n0 1\n2 4\n0 1.5\n0 1\nLevel_0/Cell\n";
    fs::write(dir.join("Header"), header).unwrap();
    // The format list always has 8 entries; the order list one per byte.
    let fmt = if bytes == 8 {
        "(64 11 52 0 1 12 0 1023)"
    } else {
        "(32 8 23 0 1 9 0 127)"
    };
    let order: Vec<String> = if little {
        (1..=bytes).rev().map(|x| x.to_string()).collect()
    } else {
        (1..=bytes).map(|x| x.to_string()).collect()
    };
    let mut file = Vec::new();
    let mut offsets = Vec::new();
    let mut min = String::new();
    let mut max = String::new();
    for bx in &boxes {
        offsets.push(file.len());
        let gb = bx.grow(g);
        let head = format!(
            "FAB ((8, {fmt}),({bytes}, ({})))(({},{},{}) ({},{},{}) (0,0,0)) 2\n",
            order.join(" "),
            gb.lo[0],
            gb.lo[1],
            gb.lo[2],
            gb.hi[0],
            gb.hi[1],
            gb.hi[2]
        );
        file.extend_from_slice(head.as_bytes());
        for c in 0..2 {
            for k in gb.lo[2]..=gb.hi[2] {
                for j in gb.lo[1]..=gb.hi[1] {
                    for i in gb.lo[0]..=gb.hi[0] {
                        let v = if bx.contains([i, j, k]) {
                            (c * 1000 + i + 10 * j + 100 * k) as f64 + 0.5
                        } else {
                            -1.0
                        };
                        match (bytes, little) {
                            (8, true) => file.extend_from_slice(&v.to_le_bytes()),
                            (8, false) => file.extend_from_slice(&v.to_be_bytes()),
                            (_, true) => file.extend_from_slice(&(v as f32).to_le_bytes()),
                            (_, false) => file.extend_from_slice(&(v as f32).to_be_bytes()),
                        }
                    }
                }
            }
        }
        let lo = |c: i64| (c * 1000 + bx.lo[0]) as f64 + 0.5;
        let hi = |c: i64| (c * 1000 + bx.hi[0] + 10 * bx.hi[1] + 100 * bx.hi[2]) as f64 + 0.5;
        min.push_str(&format!("{:e},{:e},\n", lo(0), lo(1)));
        max.push_str(&format!("{:e},{:e},\n", hi(0), hi(1)));
    }
    fs::write(dir.join("Level_0/Cell_D_00003"), file).unwrap();
    let ghost = if g == 1 {
        "(1,1,1)".to_string()
    } else {
        g.to_string()
    };
    let cell_h = format!(
        "1\n1\n2\n{ghost}\n(2 0\n((0,0,0) (3,2,1) (0,0,0))\n((4,0,0) (7,2,1) (0,0,0))\n)\n2\n\
         FabOnDisk: Cell_D_00003 {}\nFabOnDisk: Cell_D_00003 {}\n\n2,2\n{min}\n2,2\n{max}\n",
        offsets[0], offsets[1]
    );
    fs::write(dir.join("Level_0/Cell_H"), cell_h).unwrap();
    boxes.to_vec()
}

#[test]
fn f32_and_big_endian_fabs_read() {
    let tmp = TempDir::new("formats");
    for (bytes, little, g) in [
        (8, true, 0),
        (8, false, 0),
        (4, true, 0),
        (4, false, 0),
        (8, false, 1),
        (4, true, 2),
    ] {
        let dir = tmp.0.join(format!("plt-{bytes}-{little}-{g}"));
        let boxes = hand_made(&dir, bytes, little, g);
        let h = plotfile::read(&dir).unwrap_or_else(|e| panic!("{bytes} {little} {g}: {e}"));
        assert_eq!(h.vars, ["u", "v"]);
        assert_eq!((h.time, h.prob_hi), (0.25, [4.0, 1.5, 1.0]));
        let level = &h.levels[0];
        assert_eq!((level.dx, level.step), (0.5, 3));
        assert_eq!(
            level.patches.iter().map(|p| p.bx).collect::<Vec<_>>(),
            boxes
        );
        for p in &level.patches {
            for c in 0..2 {
                for i in p.bx.lo[0]..=p.bx.hi[0] {
                    for j in 0..3 {
                        for k in 0..2 {
                            let want = (c as i64 * 1000 + i + 10 * j + 100 * k) as f64 + 0.5;
                            assert_eq!(p.get(c, [i, j, k]), Some(want), "{bytes} {little} {g}");
                        }
                    }
                }
            }
        }
        let ch = cell_h(&dir, 0);
        assert_eq!(ch.nghost, [g as usize; 3]);
    }
}

/// The message of reading the plotfile `dir`, which must fail with [`GrError::Format`].
fn format_error(dir: &Path) -> (String, GrError) {
    let e = plotfile::read(dir).unwrap_err();
    assert!(matches!(e, GrError::Format { .. }), "{e:?}");
    println!("{e}");
    (e.to_string(), e)
}

fn replace_in(path: &Path, from: &str, to: &str) {
    let s = fs::read_to_string(path).unwrap();
    assert!(s.contains(from), "{from}");
    fs::write(path, s.replacen(from, to, 1)).unwrap();
}

#[test]
fn broken_plotfiles_give_errors_naming_file_level_and_box() {
    let tmp = TempDir::new("broken");
    let src = data("regression_amr/plt00008");
    let fresh = |name: &str| {
        let d = tmp.0.join(name);
        copy_dir(&src, &d);
        d
    };

    // A truncated FAB: the last FAB of Level_1/Cell_D_00000 is box 8's.
    let d = fresh("truncated");
    let f = d.join("Level_1/Cell_D_00000");
    let len = fs::metadata(&f).unwrap().len();
    fs::OpenOptions::new()
        .write(true)
        .open(&f)
        .unwrap()
        .set_len(len - 1000)
        .unwrap();
    let (m, e) = format_error(&d);
    assert!(
        m.contains("Level_1/Cell_D_00000") && m.contains("level 1, box 8"),
        "{m}"
    );
    assert!(
        m.contains("truncated") && m.contains("variable 'Weyl4_Im'"),
        "{m}"
    );
    assert!(matches!(
        e,
        GrError::Format {
            level: Some(1),
            patch: Some(8),
            ..
        }
    ));
    // Cut in the middle of a FAB's header line.
    fs::OpenOptions::new()
        .write(true)
        .open(&f)
        .unwrap()
        .set_len(2539885 + 20)
        .unwrap();
    let (m, _) = format_error(&d);
    assert!(
        m.contains("Level_1/Cell_D_00000") && m.contains("level 1, box 8"),
        "{m}"
    );

    // Cell_H with one box fewer than the Header says (consistent in itself).
    let d = fresh("count");
    let ch = d.join("Level_1/Cell_H");
    let text = fs::read_to_string(&ch).unwrap();
    let mut lines: Vec<&str> = text.lines().collect();
    // Drop box 8, its FabOnDisk line and its min and max rows.
    let rows: Vec<usize> = lines
        .iter()
        .enumerate()
        .filter(|(_, l)| l.starts_with("((48,24,8)") || l.ends_with("Cell_D_00000 2539885"))
        .map(|(i, _)| i)
        .collect();
    assert_eq!(rows.len(), 2);
    let tables: Vec<usize> = lines
        .iter()
        .enumerate()
        .filter(|(_, l)| **l == "9,31")
        .map(|(i, _)| i)
        .collect();
    for i in [tables[1] + 9, tables[0] + 9, rows[1], rows[0]] {
        lines.remove(i);
    }
    let text = lines
        .join("\n")
        .replace("(9 0", "(8 0")
        .replace("\n9\n", "\n8\n")
        .replace("9,31", "8,31");
    fs::write(&ch, text).unwrap();
    plotfile::parse_cell_h(&fs::read_to_string(&ch).unwrap()).unwrap();
    let (m, _) = format_error(&d);
    assert!(m.contains("Level_1/Cell_H") && m.contains("level 1"), "{m}");
    assert!(m.contains("8 boxes") && m.contains("9 boxes"), "{m}");
    // Only the count changed: Cell_H no longer parses.
    let d = fresh("count2");
    replace_in(&d.join("Level_1/Cell_H"), "(9 0", "(8 0");
    let (m, _) = format_error(&d);
    assert!(
        m.contains("Level_1/Cell_H") && m.contains("level 1") && m.contains("line"),
        "{m}"
    );

    // A missing level folder.
    let d = fresh("missing");
    fs::remove_dir_all(d.join("Level_1")).unwrap();
    let (m, _) = format_error(&d);
    assert!(m.contains("Level_1/Cell_H") && m.contains("level 1"), "{m}");
    assert!(m.contains("missing"), "{m}");

    // A missing data file.
    let d = fresh("nodata");
    fs::remove_file(d.join("Level_0/Cell_D_00001")).unwrap();
    let (m, _) = format_error(&d);
    assert!(
        m.contains("Level_0/Cell_D_00001") && m.contains("level 0, box 2"),
        "{m}"
    );

    // Cell_H with 30 components for the Header's 31 variables.
    let d = fresh("ncomp");
    let ch = d.join("Level_0/Cell_H");
    let text = fs::read_to_string(&ch).unwrap();
    let text: Vec<String> = text
        .lines()
        .enumerate()
        .map(|(i, l)| match i {
            2 => "30".to_string(),
            _ if l == "4,31" => "4,30".to_string(),
            _ if l.matches(',').count() == 31 => {
                let mut v: Vec<&str> = l.split(',').collect();
                v.drain(29..30);
                v.join(",")
            }
            _ => l.to_string(),
        })
        .collect();
    fs::write(&ch, text.join("\n")).unwrap();
    let (m, _) = format_error(&d);
    assert!(m.contains("Level_0/Cell_H") && m.contains("level 0"), "{m}");
    assert!(
        m.contains("30 components") && m.contains("31 variables"),
        "{m}"
    );

    // A FAB with 30 components.
    let d = fresh("fabncomp");
    let f = d.join("Level_1/Cell_D_00001");
    let mut bytes = fs::read(&f).unwrap();
    let n = bytes.iter().position(|&c| c == b'\n').unwrap();
    assert_eq!(&bytes[n - 3..n], b" 31");
    bytes[n - 1] = b'0';
    fs::write(&f, &bytes).unwrap();
    let (m, _) = format_error(&d);
    assert!(
        m.contains("Level_1/Cell_D_00001") && m.contains("level 1, box 0"),
        "{m}"
    );
    assert!(m.contains("30 components"), "{m}");

    // A FAB whose box is not Cell_H's: box 0 of level 1 is (24,24,0)..(39,39,7).
    let d = fresh("fabbox");
    let f = d.join("Level_1/Cell_D_00001");
    let mut bytes = fs::read(&f).unwrap();
    let n = bytes.iter().position(|&c| c == b'\n').unwrap();
    let line = String::from_utf8(bytes[..n].to_vec()).unwrap();
    let at = line.find("(39,39,7)").unwrap();
    bytes[at + 7] = b'6';
    fs::write(&f, &bytes).unwrap();
    let (m, _) = format_error(&d);
    assert!(
        m.contains("Level_1/Cell_D_00001") && m.contains("level 1, box 0"),
        "{m}"
    );
    assert!(m.contains("(24,24,0)..=(39,39,6)"), "{m}");

    // An offset past the end of the file.
    let d = fresh("offset");
    replace_in(
        &d.join("Level_0/Cell_H"),
        "Cell_D_00001 1015899",
        "Cell_D_00001 99999999",
    );
    let (m, _) = format_error(&d);
    assert!(
        m.contains("Level_0/Cell_D_00001") && m.contains("level 0, box 3"),
        "{m}"
    );

    // A Header box that is not the Cell_H box.
    let d = fresh("headerbox");
    replace_in(&d.join("Header"), "0 4 0.5\n8\n0 4\n", "0 4 0.5\n8\n0 3\n");
    let (m, _) = format_error(&d);
    assert!(m.contains("Header") && m.contains("level 0, box 0"), "{m}");

    // A Header whose level line disagrees with the boxes that follow.
    let d = fresh("headercount");
    replace_in(&d.join("Header"), "1 9 0.5", "1 10 0.5");
    let (m, _) = format_error(&d);
    assert!(m.contains("Header: level 1, box 9: line 90"), "{m}");

    // A domain that does not start at index 0.
    let d = fresh("domainlo");
    replace_in(
        &d.join("Header"),
        "((0,0,0) (63,63,31) (0,0,0))",
        "((2,0,0) (63,63,31) (0,0,0))",
    );
    let (m, _) = format_error(&d);
    assert!(m.contains("Header: level 1") && m.contains("not 0"), "{m}");

    // Not a plotfile.
    let (m, _) = format_error(&tmp.0.join("nothing-here"));
    assert!(m.contains("nothing-here/Header"), "{m}");
}

#[test]
fn parsers_reject_malformed_text_without_panicking() {
    let header = fs::read_to_string(data("bbh_amr/m0.4884/plt00032/Header")).unwrap();
    let h = plotfile::parse_header(&header).unwrap();
    assert_eq!(h.levels.len(), 3);
    assert_eq!(h.levels[2].boxes[0], [[3.0, 4.0], [5.0, 6.5], [0.0, 1.0]]);
    // Every prefix of the Header that ends before its last line is an error, not a panic.
    let last_line = header.trim_end().rfind('\n').unwrap() + 1;
    for n in (0..last_line).filter(|&n| header.is_char_boundary(n)) {
        assert!(plotfile::parse_header(&header[..n]).is_err(), "{n}");
    }
    for (from, to, says) in [
        ("HyperCLaw-V1.1", "HyperCLaw-V1.2", "version"),
        ("\n3\n2\n2\n", "\n2\n2\n2\n", "dimensions"),
        ("(0,0,0)) ((0,0,0) (95", "(1,1,1)) ((0,0,0) (95", "nodal"),
        ("0.25 0.25 0.25", "0.25 -0.25 0.25", "not positive"),
        ("\n0\n0\n0 4 2", "\n1\n0\n0 4 2", "Cartesian"),
        ("Level_1/Cell", "../Level_1/Cell", "relative"),
        ("chi\nh11", "chi\nchi", "twice"),
    ] {
        let e = plotfile::parse_header(&header.replacen(from, to, 1)).unwrap_err();
        let m = e.to_string();
        assert!(m.starts_with("Header: ") && m.contains(says), "{from}: {m}");
    }
    let text = fs::read_to_string(data("regression/plt00008/Level_0/Cell_H")).unwrap();
    for (from, to, says) in [
        ("1\n1\n31", "2\n1\n31", "version 2"),
        (
            "FabOnDisk: Cell_D_00000 0",
            "FabOnDisk: ../Cell_D_00000 0",
            "plain file name",
        ),
        ("\n4\nFabOnDisk", "\n5\nFabOnDisk", "5 FABs for 4 boxes"),
        ("4,31", "4,32", "4 x 32"),
    ] {
        let m = plotfile::parse_cell_h(&text.replacen(from, to, 1))
            .unwrap_err()
            .to_string();
        assert!(m.starts_with("Cell_H: ") && m.contains(says), "{from}: {m}");
    }
}

/// A small hierarchy of cell data.
fn small() -> Hierarchy {
    let bx = IndexBox::new([0, 0, 0], [3, 3, 1]).unwrap();
    let mut p = Patch::zeros(bx, 2);
    p.data
        .iter_mut()
        .enumerate()
        .for_each(|(i, v)| *v = i as f64 * 0.1 - 1.0);
    Hierarchy {
        vars: vec!["a".into(), "b".into()],
        time: 0.1,
        prob_lo: [-1.0, -1.0, 0.0],
        prob_hi: [1.0, 1.0, 1.0],
        centering: Centering::Cell,
        ref_ratios: vec![],
        levels: vec![Level {
            dx: 0.5,
            domain: bx,
            step: 7,
            patches: vec![p],
        }],
    }
}

#[test]
fn writes_replace_plotfiles_only() {
    let tmp = TempDir::new("replace");
    let dir = tmp.0.join("plt");
    let mut h = small();
    plotfile::write(&dir, &h).unwrap();
    assert_eq!(plotfile::read(&dir).unwrap(), h);
    // A second write replaces the first.
    h.time = 0.2;
    h.levels[0].patches[0].data[[1, 0, 0, 0]] = f64::NAN;
    plotfile::write(&dir, &h).unwrap();
    let back = plotfile::read(&dir).unwrap();
    assert_eq!(back.time, 0.2);
    assert!(back.levels[0].patches[0].data[[1, 0, 0, 0]].is_nan());
    // NaN is skipped in the min and max.
    let ch = cell_h(&dir, 0);
    assert!(ch.min[0][1].is_finite() && ch.max[0][1].is_finite());
    // A folder that is not a plotfile is not replaced.
    let other = tmp.0.join("other");
    fs::create_dir(&other).unwrap();
    fs::write(other.join("keep.txt"), "x").unwrap();
    let e = plotfile::write(&other, &h).unwrap_err();
    assert!(e.to_string().contains("not a plotfile"), "{e}");
    assert!(other.join("keep.txt").exists());
    // Data that a plotfile cannot hold.
    let mut v = small();
    v.centering = Centering::Vertex;
    assert!(plotfile::write(&tmp.0.join("v"), &v)
        .unwrap_err()
        .to_string()
        .contains("vertex"));
    let mut v = small();
    v.vars[1] = "b c".into();
    let e = plotfile::write(&tmp.0.join("v"), &v).unwrap_err();
    assert!(e.to_string().contains("variable 'b c'"), "{e}");
    let mut v = small();
    v.levels[0].domain.lo = [-1, 0, 0];
    let e = plotfile::write(&tmp.0.join("v"), &v).unwrap_err();
    assert!(
        e.to_string().contains("level 0") && e.to_string().contains("not 0"),
        "{e}"
    );
    let mut v = small();
    v.levels[0].patches[0].bx.hi[0] = 4;
    assert!(matches!(
        plotfile::write(&tmp.0.join("v"), &v),
        Err(GrError::Shape { .. })
    ));
    assert!(!tmp.0.join("v").exists());
    let left: Vec<_> = fs::read_dir(&tmp.0)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.'))
        .collect();
    assert!(left.is_empty(), "{left:?}");
}

/// Prints the time to read and write the largest plotfile (`--nocapture` to see it); no
/// timing is asserted.
#[test]
fn timing_of_a_three_level_plotfile() {
    let dir = data("bbh_amr/m0.4884/plt00032");
    let bytes: u64 = ["Level_0", "Level_1", "Level_2"]
        .iter()
        .flat_map(|l| fs::read_dir(dir.join(l)).unwrap())
        .map(|e| e.unwrap().metadata().unwrap().len())
        .sum();
    let _ = plotfile::read(&dir).unwrap(); // warm the page cache
    let t = Instant::now();
    let h = plotfile::read(&dir).unwrap();
    let read = t.elapsed().as_secs_f64();
    let tmp = TempDir::new("timing");
    let out = tmp.0.join("plt00032");
    let t = Instant::now();
    plotfile::write(&out, &h).unwrap();
    let write = t.elapsed().as_secs_f64();
    println!(
        "bbh_amr/m0.4884/plt00032 ({:.1} MB, 3 levels, {} boxes): read {:.1} ms, write {:.1} ms (with fsync)",
        bytes as f64 / 1e6,
        h.levels.iter().map(|l| l.patches.len()).sum::<usize>(),
        read * 1e3,
        write * 1e3
    );
}
