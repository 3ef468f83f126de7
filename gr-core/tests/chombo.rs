//! Chombo HDF5 files (`gr_core::chombo`, feature `hdf5`): the files GRChombo and AMReX
//! wrote (shared/data/grteclyn/chombo_hdf5, see its README), round trips through our writer,
//! ghost layout, and bad input.
//!
//! The expected values below were printed with h5py (`f['level_0']['data:datatype=0']`,
//! indexed by hand from the layout), an HDF5 reader independent of this crate and of the
//! hdf5-metno bindings' higher layers.

use std::path::{Path, PathBuf};

use gr_core::chombo::{self, LevelMeta, Meta};
use gr_core::{Centering, GrError, Hierarchy, IndexBox, Level, Patch};
use hdf5_metno as h5;

const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data/grteclyn/");

fn data(rel: &str) -> PathBuf {
    Path::new(DATA).join(rel)
}

const CONSTRAINTS: &str = "chombo_hdf5/ConstraintsGRChombo.hdf5";
const WEYL4: &str = "chombo_hdf5/Weyl4GRChombo.hdf5";
const AMREX: &str = "chombo_hdf5/binarybh_amr_plt00008.h5";

/// A fresh path under the system's temporary folder, removed when dropped.
struct TempPath(PathBuf);

impl TempPath {
    fn new(name: &str) -> Self {
        let p = std::env::temp_dir().join(format!("gr-chombo-{}-{name}", std::process::id()));
        let _ = std::fs::remove_file(&p);
        TempPath(p)
    }
}

impl Drop for TempPath {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

fn bx(lo: [i64; 3], hi: [i64; 3]) -> IndexBox {
    IndexBox::new(lo, hi).unwrap()
}

/// The value of variable `v` at index `p` (global) of patch `b` of level `l`.
fn at(h: &Hierarchy, l: usize, b: usize, v: usize, p: [i64; 3]) -> f64 {
    h.levels[l].patches[b].get(v, p).unwrap()
}

#[test]
fn reads_grchombo_constraints() {
    let (h, meta) = chombo::read(&data(CONSTRAINTS)).unwrap();
    assert_eq!(h.vars, ["Ham", "Mom1", "Mom2", "Mom3"]);
    assert_eq!(h.centering, Centering::Cell);
    assert_eq!(h.time, 0.0);
    assert_eq!(h.levels.len(), 1);
    assert!(h.ref_ratios.is_empty());
    let l0 = &h.levels[0];
    assert_eq!(l0.dx, 0.06666666666666667); // 1/15
    assert_eq!(l0.domain, bx([0; 3], [15; 3]));
    assert_eq!(l0.step, 0);
    assert_eq!(l0.patches.len(), 1);
    assert_eq!(l0.patches[0].bx, bx([0; 3], [15; 3]));
    assert_eq!(h.prob_lo, [0.0; 3]);
    assert_eq!(h.prob_hi, [16.0 * 0.06666666666666667; 3]);
    // The file stores no ghosts (data_attributes: ghost = outputGhost = 0).
    assert_eq!(
        meta,
        Meta {
            iteration: Some(0),
            max_level: Some(0),
            finest_ref_ratio: 2,
            levels: vec![LevelMeta {
                dt: Some(0.016666666666666666),
                ghost: [0; 3],
                output_ghost: [0; 3],
            }],
        }
    );
    // h5py: the first three values of Ham (x = 0, 1, 2 at y = z = 0), Ham at (1, 2, 3),
    // Mom3 at (3, 1, 2) and at (15, 15, 15) (the last value stored).
    assert_eq!(at(&h, 0, 0, 0, [0, 0, 0]), -62.47617037658101);
    assert_eq!(at(&h, 0, 0, 0, [1, 0, 0]), -39.07200940792498);
    assert_eq!(at(&h, 0, 0, 0, [2, 0, 0]), -24.682049061967334);
    assert_eq!(at(&h, 0, 0, 0, [1, 2, 3]), -12.021796322526699);
    assert_eq!(at(&h, 0, 0, 3, [3, 1, 2]), 0.2858922990301327);
    assert_eq!(at(&h, 0, 0, 3, [15, 15, 15]), 0.39234358319921);
    // h5py: min and max of Ham.
    let ham = h.levels[0].patches[0].data.index_axis(ndarray::Axis(0), 0);
    let min = ham.iter().copied().fold(f64::INFINITY, f64::min);
    let max = ham.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    assert_eq!((min, max), (-6280.8193030125485, 148.52623865230953));
}

#[test]
fn reads_grchombo_weyl4() {
    let (h, meta) = chombo::read(&data(WEYL4)).unwrap();
    assert_eq!(h.vars, ["Weyl4_Re", "Weyl4_Im"]);
    assert_eq!(h.levels.len(), 1);
    let l0 = &h.levels[0];
    assert_eq!(l0.dx, 0.008064516129032258); // 1/124
    assert_eq!(l0.domain, bx([0; 3], [31; 3]));
    assert_eq!(l0.patches.len(), 1);
    assert_eq!(l0.patches[0].bx, bx([0; 3], [31; 3]));
    assert_eq!(meta.levels[0].dt, Some(0.0020161290322580645));
    assert_eq!(meta.levels[0].output_ghost, [0; 3]);
    assert_eq!(meta.finest_ref_ratio, 2);
    // h5py.
    assert_eq!(at(&h, 0, 0, 0, [0, 0, 0]), -13.798194336284228);
    assert_eq!(at(&h, 0, 0, 0, [1, 0, 0]), -20.659826504278243);
    assert_eq!(at(&h, 0, 0, 0, [1, 2, 3]), -2.3621764049655853);
    assert_eq!(at(&h, 0, 0, 1, [3, 1, 2]), -8.338967119084144);
    assert_eq!(at(&h, 0, 0, 1, [31, 31, 31]), -0.09870033225863098);
}

/// The 31 components of the GRTeclyn plotfiles: the 25 CCZ4 variables, then the derived ones.
const AMR_VARS: [&str; 31] = [
    "chi", "h11", "h12", "h13", "h22", "h23", "h33", "K", "A11", "A12", "A13", "A22", "A23", "A33",
    "Theta", "Gamma1", "Gamma2", "Gamma3", "lapse", "shift1", "shift2", "shift3", "B1", "B2", "B3",
    "Ham", "Mom1", "Mom2", "Mom3", "Weyl4_Re", "Weyl4_Im",
];

#[test]
fn reads_amrex_hdf5_plotfile() {
    let (h, meta) = chombo::read(&data(AMREX)).unwrap();
    assert_eq!(h.vars, AMR_VARS);
    assert_eq!(h.time, 0.5);
    assert_eq!(h.prob_lo, [0.0; 3]);
    assert_eq!(h.prob_hi, [8.0, 8.0, 4.0]);
    assert_eq!(h.ref_ratios, [2]);
    assert_eq!(h.levels.len(), 2);
    let (l0, l1) = (&h.levels[0], &h.levels[1]);
    assert_eq!((l0.dx, l1.dx), (0.25, 0.125));
    assert_eq!((l0.step, l1.step), (8, 16));
    assert_eq!(l0.domain, bx([0; 3], [31, 31, 15]));
    assert_eq!(l1.domain, bx([0; 3], [63, 63, 31]));
    let boxes = |l: &Level| l.patches.iter().map(|p| p.bx).collect::<Vec<_>>();
    assert_eq!(
        boxes(l0),
        [
            bx([0, 0, 0], [15, 15, 15]),
            bx([16, 0, 0], [31, 15, 15]),
            bx([0, 16, 0], [15, 31, 15]),
            bx([16, 16, 0], [31, 31, 15]),
        ]
    );
    assert_eq!(l1.patches.len(), 9);
    assert_eq!(l1.patches[0].bx, bx([24, 24, 0], [39, 39, 7]));
    assert_eq!(l1.patches[8].bx, bx([48, 24, 8], [55, 39, 15]));
    assert_eq!(l1.n_points(), 20480);
    // AMReX writes no dt, iteration, max_level or data_attributes; its finest ref_ratio is 1.
    assert_eq!(
        meta,
        Meta {
            iteration: None,
            max_level: None,
            finest_ref_ratio: 1,
            levels: vec![LevelMeta::default(); 2],
        }
    );
    // h5py: chi and Weyl4_Im in the first box of each level.
    assert_eq!(at(&h, 0, 0, 0, [0, 0, 0]), 0.6997224187781402);
    assert_eq!(at(&h, 0, 0, 0, [1, 2, 3]), 0.6775590812834549);
    assert_eq!(at(&h, 0, 0, 30, [3, 1, 2]), -0.0004429056042471111);
    assert_eq!(at(&h, 0, 0, 30, [15, 15, 15]), -0.002358322102200294);
    assert_eq!(at(&h, 0, 1, 0, [16, 0, 0]), 0.6627910324955225);
    assert_eq!(at(&h, 1, 0, 0, [24, 24, 0]), 0.39450494409394954);
    assert_eq!(at(&h, 1, 0, 0, [25, 26, 3]), 0.3924497107715737);
    assert_eq!(at(&h, 1, 0, 30, [27, 25, 2]), -0.02432697215783779);
    assert_eq!(at(&h, 1, 1, 0, [0, 24, 0]), 0.5485568129341251);
}

/// The patches of level 0 that meet some index boxes read alone, equal to those of the whole
/// file; the finer level has none; a cover outside the domain reads no patch.
#[test]
fn the_patches_covering_some_boxes_read_alone() {
    let path = data("chombo_hdf5/binarybh_amr_plt00008.h5");
    let (all, meta) = chombo::read(&path).unwrap();
    let level = &all.levels[0];
    assert!(level.patches.len() > 1 && all.levels.len() == 2);
    let first = level.patches[0].bx;
    for cover in [
        vec![bx(first.lo, first.lo)],
        vec![bx(first.hi, first.hi.map(|v| v + 1))],
        vec![bx([-10; 3], [-5; 3])],
    ] {
        let (part, part_meta) = chombo::read_covering(&path, 0, &cover).unwrap();
        let meets: Vec<Patch> = level
            .patches
            .iter()
            .filter(|p| cover.iter().any(|c| c.intersect(&p.bx).is_some()))
            .cloned()
            .collect();
        assert_eq!(part.levels[0].patches, meets, "{cover:?}");
        assert!(part.levels[1].patches.is_empty());
        assert_eq!((part.time, part.levels[0].dx), (all.time, level.dx));
        assert_eq!(part_meta, meta);
    }
}

/// The FABs of one level of an AMReX plotfile, decoded from its `Cell_H` and `Cell_D_*`
/// files (native AMReX format, independent of HDF5): each FAB's box and its values, in file
/// order (component slowest, x fastest).
fn plotfile_fabs(level_dir: &Path) -> Vec<(IndexBox, Vec<f64>)> {
    let header = std::fs::read_to_string(level_dir.join("Cell_H")).unwrap();
    let ints = |s: &str| -> [i64; 3] {
        let v: Vec<i64> = s.split(',').map(|x| x.trim().parse().unwrap()).collect();
        [v[0], v[1], v[2]]
    };
    header
        .lines()
        .filter_map(|l| l.strip_prefix("FabOnDisk: "))
        .map(|l| {
            let (name, offset) = l.split_once(' ').unwrap();
            let bytes = std::fs::read(level_dir.join(name)).unwrap();
            let start: usize = offset.trim().parse().unwrap();
            let nl = start + bytes[start..].iter().position(|&c| c == b'\n').unwrap();
            let head = std::str::from_utf8(&bytes[start..nl]).unwrap();
            // FAB ((8, (64 11 52 0 1 12 0 1023)),(8, (8 7 6 5 4 3 2 1)))((lo) (hi) (t)) ncomp:
            // IEEE float64, little endian.
            let real_desc = "FAB ((8, (64 11 52 0 1 12 0 1023)),(8, (8 7 6 5 4 3 2 1)))";
            let rest = head.strip_prefix(real_desc).expect(head);
            let (b, ncomp) = rest.rsplit_once(' ').unwrap();
            let ncomp: usize = ncomp.parse().unwrap();
            let corners: Vec<&str> = b
                .trim_matches(|c| c == '(' || c == ')')
                .split(") (")
                .collect();
            let fab_box = bx(ints(corners[0].trim_matches('(')), ints(corners[1]));
            let n = ncomp * fab_box.n_points();
            let values = bytes[nl + 1..nl + 1 + 8 * n]
                .chunks_exact(8)
                .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
                .collect();
            (fab_box, values)
        })
        .collect()
}

/// `binarybh_amr_plt00008.h5` holds the state of the plotfile `regression_amr/plt00008`,
/// bit-identical in values (README): our reading of the HDF5 file against a decode of the
/// plotfile's own binary FABs, every value of every component on both levels.
#[test]
fn amrex_hdf5_matches_the_plotfile_bit_for_bit() {
    let (h, _) = chombo::read(&data(AMREX)).unwrap();
    for (l, level) in h.levels.iter().enumerate() {
        let fabs = plotfile_fabs(&data(&format!("regression_amr/plt00008/Level_{l}")));
        assert_eq!(fabs.len(), level.patches.len(), "level {l}");
        for (b, ((fab_box, values), patch)) in fabs.iter().zip(&level.patches).enumerate() {
            assert_eq!(*fab_box, patch.bx, "level {l} box {b}");
            let [nx, ny, nz] = patch.bx.shape();
            assert_eq!(values.len(), h.vars.len() * nx * ny * nz);
            for (n, v) in values.iter().enumerate() {
                let (i, j, k, c) = (n % nx, n / nx % ny, n / (nx * ny) % nz, n / (nx * ny * nz));
                let ours = patch.data[[c, i, j, k]];
                assert_eq!(
                    ours.to_bits(),
                    v.to_bits(),
                    "level {l} box {b} {} at ({i}, {j}, {k}): {ours} vs plotfile {v}",
                    h.vars[c]
                );
            }
        }
    }
}

/// Asserts that two hierarchies agree bit for bit, values, spacings and corners included.
fn assert_bit_identical(a: &Hierarchy, b: &Hierarchy) {
    assert_eq!(a.vars, b.vars);
    assert_eq!(a.time.to_bits(), b.time.to_bits());
    assert_eq!(a.prob_lo.map(f64::to_bits), b.prob_lo.map(f64::to_bits));
    assert_eq!(a.prob_hi.map(f64::to_bits), b.prob_hi.map(f64::to_bits));
    assert_eq!(a.centering, b.centering);
    assert_eq!(a.ref_ratios, b.ref_ratios);
    assert_eq!(a.levels.len(), b.levels.len());
    for (l, (la, lb)) in a.levels.iter().zip(&b.levels).enumerate() {
        assert_eq!(la.dx.to_bits(), lb.dx.to_bits(), "level {l}");
        assert_eq!((la.domain, la.step), (lb.domain, lb.step), "level {l}");
        assert_eq!(la.patches.len(), lb.patches.len(), "level {l}");
        for (pa, pb) in la.patches.iter().zip(&lb.patches) {
            assert_eq!(pa.bx, pb.bx, "level {l}");
            assert!(pa.data.is_standard_layout() && pb.data.is_standard_layout());
            assert_eq!(pa.data.shape(), pb.data.shape());
            assert!(
                pa.data
                    .iter()
                    .zip(&pb.data)
                    .all(|(x, y)| x.to_bits() == y.to_bits()),
                "level {l} patch {}",
                pa.bx
            );
        }
    }
}

/// A stored box, as the test reads it (field names as in the Chombo layout).
#[derive(h5::H5Type, Clone, Copy)]
#[repr(C)]
struct RawBox {
    lo_i: i32,
    lo_j: i32,
    lo_k: i32,
    hi_i: i32,
    hi_j: i32,
    hi_k: i32,
}

/// The raw `boxes`, offsets and values of level `l` of a file, read with hdf5-metno directly.
fn raw_level(path: &Path, l: usize) -> (Vec<[i32; 6]>, Vec<i64>, Vec<u64>) {
    let f = h5::File::open(path).unwrap();
    let g = f.group(&format!("level_{l}")).unwrap();
    let boxes = g.dataset("boxes").unwrap().read_raw::<RawBox>().unwrap();
    let offsets = g
        .dataset("data:offsets=0")
        .unwrap()
        .read_raw::<i64>()
        .unwrap();
    let values = g
        .dataset("data:datatype=0")
        .unwrap()
        .read_raw::<f64>()
        .unwrap();
    (
        boxes
            .iter()
            .map(|b| [b.lo_i, b.lo_j, b.lo_k, b.hi_i, b.hi_j, b.hi_k])
            .collect(),
        offsets,
        values.iter().map(|v| v.to_bits()).collect(),
    )
}

/// HDF5 → ours → HDF5 → ours for the three files: the second reading equals the first bit
/// for bit (data and metadata), and the file we wrote stores the same boxes, offsets and
/// values as the original.
#[test]
fn round_trip_is_bit_identical() {
    for (i, file) in [CONSTRAINTS, WEYL4, AMREX].into_iter().enumerate() {
        let original = data(file);
        let (h, meta) = chombo::read(&original).unwrap();
        let tmp = TempPath::new(&format!("round-trip-{i}.hdf5"));
        chombo::write(&tmp.0, &h, &meta).unwrap();
        let (h2, meta2) = chombo::read(&tmp.0).unwrap();
        assert_bit_identical(&h, &h2);
        assert_eq!(meta, meta2, "{file}");
        for l in 0..h.levels.len() {
            assert!(
                raw_level(&original, l) == raw_level(&tmp.0, l),
                "{file} level {l}"
            );
        }
    }
}

/// Writes the GRChombo layout: scalar attributes, strings of their own length,
/// `data_attributes`, and nothing left beside the file.
#[test]
fn writes_the_grchombo_layout() {
    let (h, meta) = chombo::read(&data(AMREX)).unwrap();
    let dir = std::env::temp_dir().join(format!("gr-chombo-{}-layout", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("plt.hdf5");
    chombo::write(&path, &h, &meta).unwrap();
    let names: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names, ["plt.hdf5"], "no temporary file left");
    let f = h5::File::open(&path).unwrap();
    for name in ["num_components", "num_levels", "time"] {
        assert!(f.attr(name).unwrap().is_scalar(), "{name}");
    }
    assert_eq!(
        f.attr("num_components")
            .unwrap()
            .read_scalar::<i32>()
            .unwrap(),
        31
    );
    let c = f.attr("component_18").unwrap();
    assert_eq!(c.dtype().unwrap().size(), "lapse".len());
    let l1 = f.group("level_1").unwrap();
    for name in ["dx", "time", "prob_domain", "ref_ratio", "steps"] {
        assert!(l1.attr(name).unwrap().is_scalar(), "{name}");
    }
    assert_eq!(l1.attr("steps").unwrap().read_scalar::<i32>().unwrap(), 16);
    assert!(l1
        .attr_names()
        .unwrap()
        .iter()
        .all(|n| n != "dt" && n != "prob_lo"));
    let da = l1.group("data_attributes").unwrap();
    assert_eq!(da.attr("comps").unwrap().read_scalar::<i32>().unwrap(), 31);
    let g = f.group("Chombo_global").unwrap();
    assert_eq!(g.attr("SpaceDim").unwrap().read_scalar::<i32>().unwrap(), 3);
    drop((f, l1, da, g));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A two-level hierarchy with values from a formula of (variable, level, index); the patches
/// cover `valid` grown by `ghost`.
fn synthetic(ghost: [i64; 3]) -> (Hierarchy, Meta) {
    let value = |v: usize, l: usize, p: [i64; 3]| {
        (v * 1000 + l * 100) as f64 + p[0] as f64 + 0.01 * p[1] as f64 + 1e-4 * p[2] as f64
    };
    let valid = [
        vec![bx([0, 0, 0], [7, 7, 3]), bx([8, 0, 0], [15, 7, 3])],
        vec![bx([4, 2, 0], [11, 9, 5])],
    ];
    let levels = valid
        .iter()
        .enumerate()
        .map(|(l, boxes)| Level {
            dx: 0.5 / (1 << l) as f64,
            domain: bx(
                [0; 3],
                [16 * (1 << l) - 1, 8 * (1 << l) - 1, 4 * (1 << l) - 1],
            ),
            step: 3 * l as u64,
            patches: boxes
                .iter()
                .map(|b| {
                    let g = b.grow_by(ghost);
                    let mut p = Patch::zeros(g, 3);
                    for ((v, i, j, k), x) in p.data.indexed_iter_mut() {
                        *x = value(
                            v,
                            l,
                            [g.lo[0] + i as i64, g.lo[1] + j as i64, g.lo[2] + k as i64],
                        );
                    }
                    p
                })
                .collect(),
        })
        .collect();
    let h = Hierarchy {
        vars: vec!["chi".into(), "K".into(), "a_long_variable_name".into()],
        time: 1.25,
        prob_lo: [-4.0, -2.0, 0.0],
        prob_hi: [4.0, 2.0, 2.0],
        centering: Centering::Cell,
        ref_ratios: vec![2],
        levels,
    };
    let meta = Meta {
        iteration: Some(12),
        max_level: Some(3),
        finest_ref_ratio: 2,
        levels: vec![
            LevelMeta {
                dt: Some(0.125),
                ghost: [3; 3],
                output_ghost: ghost,
            };
            2
        ],
    };
    (h, meta)
}

/// With outputGhost g, the file's boxes are the valid boxes and each box's data covers the
/// box grown by g (x fastest, component slowest); reading gives the grown patches back.
#[test]
fn ghosts_are_stored_around_the_valid_boxes() {
    let ghost = [1, 2, 3];
    let (h, meta) = synthetic(ghost);
    let tmp = TempPath::new("ghosts.hdf5");
    chombo::write(&tmp.0, &h, &meta).unwrap();

    // The layout, decoded by hand.
    let (boxes, offsets, values) = raw_level(&tmp.0, 0);
    assert_eq!(boxes, [[0, 0, 0, 7, 7, 3], [8, 0, 0, 15, 7, 3]]);
    let grown = 3 * (8 + 2) * (8 + 4) * (4 + 6);
    assert_eq!(offsets, [0, grown, 2 * grown]);
    // Box 1, variable 2, index (7, -2, -3): the first stored value of variable 2, which is
    // the low corner of the grown box.
    let n = (grown / 3) as usize;
    let first = f64::from_bits(values[grown as usize + 2 * n]);
    assert_eq!(first, 2000.0 + 7.0 - 0.02 - 3e-4);
    // The next value is one step along x.
    let second = f64::from_bits(values[grown as usize + 2 * n + 1]);
    assert_eq!(second, 2000.0 + 8.0 - 0.02 - 3e-4);
    let f = h5::File::open(&tmp.0).unwrap();
    let da = f.group("level_1/data_attributes").unwrap();
    #[derive(h5::H5Type, Clone, Copy, Debug, PartialEq)]
    #[repr(C)]
    struct IntVect {
        intvecti: i32,
        intvectj: i32,
        intvectk: i32,
    }
    let og = da
        .attr("outputGhost")
        .unwrap()
        .read_scalar::<IntVect>()
        .unwrap();
    assert_eq!((og.intvecti, og.intvectj, og.intvectk), (1, 2, 3));
    let prob_lo = f.group("level_0").unwrap().attr("prob_lo").unwrap();
    assert!(
        prob_lo.is_scalar(),
        "prob_lo as Chombo's compound real vector"
    );
    drop((da, prob_lo, f));

    let (h2, meta2) = chombo::read(&tmp.0).unwrap();
    assert_bit_identical(&h, &h2);
    assert_eq!(meta, meta2);
    let p = &h2.levels[1].patches[0];
    assert_eq!(p.bx, bx([3, 0, -3], [12, 11, 8]));
    assert_eq!(meta2.levels[1].valid_box(p), bx([4, 2, 0], [11, 9, 5]));
    assert_eq!(p.get(1, [3, 0, -3]), Some(1100.0 + 3.0 + 0.0 - 3e-4));
}

#[test]
fn write_refuses_what_the_layout_cannot_hold() {
    let (h, meta) = synthetic([0; 3]);
    let tmp = TempPath::new("refused.hdf5");
    let what = |r: gr_core::Result<()>| match r {
        Err(GrError::Hdf5 { path, level, what }) => {
            assert_eq!(path, tmp.0);
            (level, what)
        }
        other => panic!("expected an HDF5 error, got {other:?}"),
    };

    let mut vertex = h.clone();
    vertex.centering = Centering::Vertex;
    assert!(what(chombo::write(&tmp.0, &vertex, &meta))
        .1
        .contains("cell-centred"));

    let mut wide = meta.clone();
    wide.levels[1].output_ghost = [0, 4, 0];
    let (level, msg) = what(chombo::write(&tmp.0, &h, &wide));
    assert_eq!(level, Some(1));
    assert!(msg.contains("smaller than its outputGhost"), "{msg}");

    let mut short = meta.clone();
    short.levels.pop();
    assert!(what(chombo::write(&tmp.0, &h, &short)).1.contains("levels"));

    let mut far = h.clone();
    far.levels[0].patches[0] = Patch::zeros(bx([1 << 31, 0, 0], [(1 << 31) + 1, 1, 1]), 3);
    let (level, msg) = what(chombo::write(&tmp.0, &far, &meta));
    assert_eq!(level, Some(0));
    assert!(msg.contains("32-bit"), "{msg}");
    assert!(!tmp.0.exists(), "nothing written");
}

/// Copies `src` to a temporary file and edits it with hdf5-metno.
fn broken(src: &Path, name: &str, edit: impl FnOnce(&h5::File)) -> TempPath {
    let tmp = TempPath::new(name);
    std::fs::copy(src, &tmp.0).unwrap();
    let f = h5::File::open_rw(&tmp.0).unwrap();
    edit(&f);
    f.close().unwrap();
    tmp
}

/// The level and message of a [`GrError::Hdf5`] about `path`.
fn hdf5_error(path: &Path) -> (Option<usize>, String) {
    match chombo::read(path) {
        Err(e @ GrError::Hdf5 { .. }) => {
            let shown = e.to_string();
            let GrError::Hdf5 {
                path: p,
                level,
                what,
            } = e
            else {
                unreachable!()
            };
            assert_eq!(p, path);
            assert!(shown.contains(&path.display().to_string()), "{shown}");
            (level, what)
        }
        other => panic!("expected an HDF5 error, got {other:?}"),
    }
}

#[test]
fn bad_input_is_an_error_naming_file_and_level() {
    // A missing file.
    let missing = Path::new(DATA).join("chombo_hdf5/no_such_file.hdf5");
    match chombo::read(&missing) {
        Err(GrError::Io { path, .. }) => assert_eq!(path, missing),
        other => panic!("expected an I/O error, got {other:?}"),
    }

    // A file that is not HDF5.
    let not_hdf5 = TempPath::new("not-hdf5.hdf5");
    std::fs::write(&not_hdf5.0, b"plain text").unwrap();
    let (level, what) = hdf5_error(&not_hdf5.0);
    assert_eq!(level, None);
    assert!(what.contains("opening as HDF5"), "{what}");

    let (h, meta) = synthetic([2; 3]);
    let good = TempPath::new("good.hdf5");
    chombo::write(&good.0, &h, &meta).unwrap();

    // A missing level group.
    let f = broken(&good.0, "no-level.hdf5", |f| f.unlink("level_1").unwrap());
    let (level, what) = hdf5_error(&f.0);
    assert_eq!(level, Some(1));
    assert!(what.contains("missing group 'level_1'"), "{what}");

    // Offsets that disagree with the box sizes (box 0 of level 0 one value too long).
    let f = broken(&good.0, "bad-offsets.hdf5", |f| {
        let d = f.dataset("level_0/data:offsets=0").unwrap();
        let mut o = d.read_raw::<i64>().unwrap();
        o[1] += 1;
        d.write_raw(&o).unwrap();
    });
    let (level, what) = hdf5_error(&f.0);
    assert_eq!(level, Some(0));
    assert!(
        what.contains("box 0") && what.contains("outputGhost [2, 2, 2]"),
        "{what}"
    );

    // Offsets that point past the data.
    let f = broken(&good.0, "short-data.hdf5", |f| {
        let g = f.group("level_1").unwrap();
        let d = g.dataset("data:datatype=0").unwrap();
        let v = d.read_raw::<f64>().unwrap();
        g.unlink("data:datatype=0").unwrap();
        g.new_dataset_builder()
            .with_data(&v[..v.len() - 1])
            .create("data:datatype=0")
            .unwrap();
    });
    let (level, what) = hdf5_error(&f.0);
    assert_eq!(level, Some(1));
    assert!(what.contains("points past"), "{what}");

    // A missing component name.
    let f = broken(&data(CONSTRAINTS), "no-component.hdf5", |f| {
        f.delete_attr("component_2").unwrap()
    });
    let (level, what) = hdf5_error(&f.0);
    assert_eq!(level, None);
    assert!(what.contains("missing attribute 'component_2'"), "{what}");

    // A missing dx.
    let f = broken(&data(WEYL4), "no-dx.hdf5", |f| {
        f.group("level_0").unwrap().delete_attr("dx").unwrap()
    });
    let (level, what) = hdf5_error(&f.0);
    assert_eq!(level, Some(0));
    assert!(what.contains("missing attribute 'dx'"), "{what}");

    // Two dimensions.
    let f = broken(&good.0, "2d.hdf5", |f| {
        let g = f.group("Chombo_global").unwrap();
        g.delete_attr("SpaceDim").unwrap();
        g.new_attr::<i32>()
            .create("SpaceDim")
            .unwrap()
            .write_scalar(&2)
            .unwrap();
    });
    assert!(hdf5_error(&f.0).1.contains("SpaceDim is 2"));

    // A box with hi below lo.
    let f = broken(&good.0, "inverted-box.hdf5", |f| {
        let inverted = RawBox {
            lo_i: 9,
            lo_j: 9,
            lo_k: 9,
            hi_i: 0,
            hi_j: 0,
            hi_k: 0,
        };
        let d = f.dataset("level_1/boxes").unwrap();
        d.write_raw(&[inverted]).unwrap();
    });
    let (level, what) = hdf5_error(&f.0);
    assert_eq!(level, Some(1));
    assert!(
        what.contains("box 0") && what.contains("below lo"),
        "{what}"
    );
}
