//! `sr::plot`: the PNG files are written atomically, decode, have the documented size and
//! real content (many colours, the series' colours, one colour scale shared by the panels),
//! and bad input is an error naming the file, never a panic.

use std::collections::HashSet;
use std::fs;
use std::path::{Path, PathBuf};

use gr_examples::sr::plot::{
    slice_comparison, slice_comparison_size, training_curves, PlotError, Series, MAX_PANELS,
    TRAINING_CURVES_SIZE,
};
use ndarray::Array2;
use plotters::style::colors::colormaps::ViridisRGB;

fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("sr-plot-{name}"));
    let _ = fs::remove_dir_all(&dir);
    fs::create_dir_all(&dir).unwrap();
    dir
}

/// A decoded RGB image.
struct Image {
    width: u32,
    height: u32,
    rgb: Vec<u8>,
}

impl Image {
    fn pixel(&self, x: u32, y: u32) -> [u8; 3] {
        let o = 3 * (y * self.width + x) as usize;
        [self.rgb[o], self.rgb[o + 1], self.rgb[o + 2]]
    }

    fn colours(&self) -> HashSet<[u8; 3]> {
        self.rgb
            .chunks_exact(3)
            .map(|c| [c[0], c[1], c[2]])
            .collect()
    }

    /// How many pixels are within `tol` of `c` in every channel.
    fn count_near(&self, c: [u8; 3], tol: u8) -> usize {
        self.rgb
            .chunks_exact(3)
            .filter(|p| (0..3).all(|k| p[k].abs_diff(c[k]) <= tol))
            .count()
    }
}

/// Decodes the PNG file `path` (8-bit RGB, as the plots are written).
fn decode(path: &Path) -> Image {
    let bytes = fs::read(path).unwrap();
    assert_eq!(
        &bytes[..8],
        b"\x89PNG\r\n\x1a\n",
        "{}: PNG signature",
        path.display()
    );
    let decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    let mut reader = decoder.read_info().unwrap();
    let mut rgb = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut rgb).unwrap();
    assert_eq!(info.color_type, png::ColorType::Rgb);
    assert_eq!(info.bit_depth, png::BitDepth::Eight);
    rgb.truncate(info.buffer_size());
    Image {
        width: info.width,
        height: info.height,
        rgb,
    }
}

/// The files in `dir`, sorted.
fn listing(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

/// The four curves of an SR run: noisy decaying losses of the model and flat baselines.
fn sr_series() -> Vec<Series> {
    let decay = |a: f64, rate: f64, floor: f64| -> Vec<(f64, f64)> {
        (0..200)
            .map(|e| {
                let t = f64::from(e);
                (
                    t,
                    floor + a * (-rate * t).exp() * (1.0 + 0.1 * (1.7 * t).sin()),
                )
            })
            .collect()
    };
    let flat = |v: f64| -> Vec<(f64, f64)> { (0..200).map(|e| (f64::from(e), v)).collect() };
    vec![
        Series {
            label: "L_GR model".into(),
            points: decay(3e-2, 0.03, 2e-5),
        },
        Series {
            label: "L_GR baseline (interpolation)".into(),
            points: flat(4e-3),
        },
        Series {
            label: "L1 model".into(),
            points: decay(1e-1, 0.02, 1e-3),
        },
        Series {
            label: "L1 baseline".into(),
            points: flat(2e-2),
        },
    ]
}

/// The first four colours of the series palette (matplotlib's `tab10`).
const SERIES_COLOURS: [[u8; 3]; 4] = [[31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40]];

fn assert_names(err: &PlotError, path: &Path) {
    let msg = err.to_string();
    assert!(
        msg.contains(&path.display().to_string()),
        "error does not name {}: {msg}",
        path.display()
    );
}

#[test]
fn training_curves_linear_and_log() {
    let dir = scratch("curves");
    for log_y in [false, true] {
        let path = dir.join(format!("curves_log{log_y}.png"));
        training_curves(&path, "SR training", "epoch", "loss", &sr_series(), log_y).unwrap();
        let img = decode(&path);
        assert_eq!((img.width, img.height), TRAINING_CURVES_SIZE);
        // White background, black axes and text, anti-aliased text and lines.
        let colours = img.colours();
        assert!(colours.len() > 100, "only {} colours", colours.len());
        assert!(img.count_near([255, 255, 255], 0) > 300_000);
        assert!(img.count_near([0, 0, 0], 40) > 500, "no axes or text");
        // Every series is drawn in its own colour (its curve and its legend line).
        for c in SERIES_COLOURS {
            let n = img.count_near(c, 10);
            assert!(n > 150, "colour {c:?}: {n} pixels");
        }
    }
    assert_eq!(listing(&dir), ["curves_logfalse.png", "curves_logtrue.png"]);
}

/// On a log scale the points a log axis cannot show are skipped; the line is broken there.
#[test]
fn training_curves_skip_unplottable_points() {
    let dir = scratch("curves-skip");
    let mut series = sr_series();
    series[0].points[10].1 = f64::NAN;
    series[0].points[11].1 = 0.0;
    series[0].points[12].1 = -1.0;
    series[0].points[13].0 = f64::INFINITY;
    series[2].points.iter_mut().for_each(|p| p.1 = -p.1);
    series.push(Series {
        label: "no points".into(),
        points: vec![],
    });
    let path = dir.join("skip.png");
    training_curves(&path, "t", "epoch", "loss", &series, true).unwrap();
    let img = decode(&path);
    assert_eq!((img.width, img.height), TRAINING_CURVES_SIZE);
    // Series 2 (all negative) has only its legend line: far fewer pixels than the others.
    let drawn = img.count_near(SERIES_COLOURS[0], 10);
    let legend_only = img.count_near(SERIES_COLOURS[2], 10);
    assert!(legend_only < drawn / 4, "{legend_only} vs {drawn}");

    // The same on a linear scale: negatives are fine, only non-finite points are skipped.
    training_curves(&path, "t", "epoch", "loss", &series, false).unwrap();
    let img = decode(&path);
    assert!(img.count_near(SERIES_COLOURS[2], 10) > 150);

    // A single point, and a constant series (degenerate axis ranges).
    let one = [Series {
        label: "one".into(),
        points: vec![(3.0, 5.0)],
    }];
    training_curves(&path, "t", "x", "y", &one, true).unwrap();
    assert!(decode(&path).count_near(SERIES_COLOURS[0], 10) > 20);
    // Extreme magnitudes draw without overflow.
    let wide = [Series {
        label: "wide".into(),
        points: vec![(-1e308, -1e308), (1e308, 1e308), (0.0, 1e-300)],
    }];
    training_curves(&path, "t", "x", "y", &wide, false).unwrap();
    training_curves(&path, "t", "x", "y", &wide, true).unwrap();
    assert_eq!(listing(&dir), ["skip.png"]);
}

#[test]
fn training_curves_errors_name_the_file() {
    let dir = scratch("curves-err");
    let path = dir.join("c.png");
    let err = training_curves(&path, "t", "x", "y", &[], false).unwrap_err();
    assert!(matches!(err, PlotError::InvalidInput { .. }), "{err}");
    assert_names(&err, &path);
    assert!(err.to_string().contains("no series"), "{err}");

    let nothing = [
        Series {
            label: "empty".into(),
            points: vec![],
        },
        Series {
            label: "nan".into(),
            points: vec![(0.0, f64::NAN), (f64::NAN, 1.0)],
        },
    ];
    let err = training_curves(&path, "t", "x", "y", &nothing, false).unwrap_err();
    assert!(matches!(err, PlotError::InvalidInput { .. }), "{err}");
    assert_names(&err, &path);
    let non_positive = [Series {
        label: "zero".into(),
        points: vec![(0.0, 0.0), (1.0, -2.0)],
    }];
    let err = training_curves(&path, "t", "x", "y", &non_positive, true).unwrap_err();
    assert!(err.to_string().contains("log scale"), "{err}");
    assert_names(&err, &path);
    assert!(listing(&dir).is_empty(), "{:?}", listing(&dir));

    let missing = dir.join("no-such-folder").join("c.png");
    let err = training_curves(&missing, "t", "x", "y", &sr_series(), false).unwrap_err();
    assert!(matches!(err, PlotError::Io { .. }), "{err}");
    assert_names(&err, &missing);
    assert!(listing(&dir).is_empty(), "{:?}", listing(&dir));
}

/// A failure after the temporary file was written (the rename onto a folder fails) removes
/// it; a later write replaces an existing file and leaves only it.
#[test]
fn writes_are_atomic() {
    let dir = scratch("atomic");
    let blocker = dir.join("taken.png");
    fs::create_dir(&blocker).unwrap();
    fs::write(blocker.join("inside"), b"keep").unwrap();
    let err = training_curves(&blocker, "t", "x", "y", &sr_series(), false).unwrap_err();
    assert!(matches!(err, PlotError::Io { .. }), "{err}");
    assert_names(&err, &blocker);
    assert!(err.to_string().contains("renaming temporary file"), "{err}");
    assert_eq!(listing(&dir), ["taken.png"]);
    assert_eq!(fs::read(blocker.join("inside")).unwrap(), b"keep");

    let path = dir.join("p.png");
    fs::write(&path, b"old contents").unwrap();
    let a = Array2::from_shape_fn((8, 8), |(i, j)| (i * j) as f64);
    slice_comparison(&path, "t", &[("a", a.view())], false).unwrap();
    assert_eq!(decode(&path).width, slice_comparison_size(1).0);
    assert_eq!(listing(&dir), ["p.png", "taken.png"]);
    // An invalid call leaves the existing file as it was.
    let before = fs::read(&path).unwrap();
    assert!(slice_comparison(&path, "t", &[], false).is_err());
    assert_eq!(fs::read(&path).unwrap(), before);
    assert_eq!(listing(&dir), ["p.png", "taken.png"]);
}

/// A smooth field with a sign change and a peak, shape (nx, ny).
fn field(nx: usize, ny: usize, scale: f64) -> Array2<f64> {
    Array2::from_shape_fn((nx, ny), |(i, j)| {
        let x = i as f64 / nx as f64 - 0.4;
        let y = j as f64 / ny as f64 - 0.5;
        scale * ((-30.0 * (x * x + y * y)).exp() - 0.2 * (6.0 * x).sin())
    })
}

#[test]
fn slice_comparison_three_panels() {
    let dir = scratch("slices");
    let interp = field(40, 40, 1e-2);
    let model = field(40, 40, 1e-4);
    let projected = field(40, 40, 1e-6);
    let panels = [
        ("H, interpolation", interp.view()),
        ("H, model", model.view()),
        ("H, model + projection", projected.view()),
    ];
    for log_abs in [true, false] {
        let path = dir.join(format!("h_log{log_abs}.png"));
        slice_comparison(&path, "Hamiltonian constraint, z = 0", &panels, log_abs).unwrap();
        let img = decode(&path);
        assert_eq!((img.width, img.height), slice_comparison_size(3));
        assert_eq!(slice_comparison_size(3), (3 * 360 + 170, 430));
        let colours = img.colours();
        assert!(colours.len() > 200, "only {} colours", colours.len());
        assert!(img.count_near([0, 0, 0], 40) > 500, "no axes or text");
    }
    // On log10 |H| the three panels sit two decades apart: their centres differ in colour.
    let img = decode(&dir.join("h_logtrue.png"));
    let centre = |k: u32| img.pixel(k * 360 + 190, 40 + 200);
    assert_ne!(centre(0), centre(1));
    assert_ne!(centre(1), centre(2));
    // The colour bar spans the whole viridis map: its darkest and brightest ends are there.
    assert!(img.count_near(rgb(ViridisRGB::get_color(0.0)), 3) > 100);
    assert!(img.count_near(rgb(ViridisRGB::get_color(1.0)), 3) > 100);
}

fn rgb(c: plotters::style::RGBColor) -> [u8; 3] {
    [c.0, c.1, c.2]
}

/// One scale for all panels: a panel of zeros and a panel of ones are the two ends of the
/// map (with a scale per panel they would be the same colour); NaN cells are grey.
#[test]
fn slice_comparison_shares_one_colour_scale() {
    let dir = scratch("slices-shared");
    let path = dir.join("shared.png");
    let zeros = Array2::<f64>::zeros((16, 16));
    let ones = Array2::<f64>::ones((16, 16));
    let mut holes = Array2::from_elem((16, 16), 0.5);
    holes[[8, 8]] = f64::NAN;
    holes[[7, 8]] = f64::NAN;
    holes[[8, 7]] = f64::NAN;
    holes[[7, 7]] = f64::NAN;
    let panels = [
        ("zeros", zeros.view()),
        ("ones", ones.view()),
        ("holes", holes.view()),
    ];
    slice_comparison(&path, "shared", &panels, false).unwrap();
    let img = decode(&path);
    let lo = rgb(ViridisRGB::get_color(0.0));
    let hi = rgb(ViridisRGB::get_color(1.0));
    let mid = rgb(ViridisRGB::get_color(0.5));
    // A pixel of each panel's plotting area, away from the centre.
    let at = |k: u32| img.pixel(k * 360 + 120, 40 + 120);
    assert_eq!(at(0), lo);
    assert_eq!(at(1), hi);
    assert_eq!(at(2), mid);
    // The NaN cells in the middle of panel 2 are grey.
    assert!(img.count_near([160, 160, 160], 0) > 400);
}

#[test]
fn slice_comparison_log_abs_and_shapes() {
    let dir = scratch("slices-log");
    let path = dir.join("log.png");
    // Zeros have no log: grey cells, the rest on the scale.
    let mut a = field(24, 12, 1.0);
    a.row_mut(3).fill(0.0);
    slice_comparison(&path, "wide", &[("a", a.view()), ("b", a.view())], true).unwrap();
    let img = decode(&path);
    assert_eq!((img.width, img.height), slice_comparison_size(2));
    assert!(img.count_near([160, 160, 160], 0) > 100);
    // A tall slice and a single cell.
    let tall = field(5, 50, 1.0);
    slice_comparison(&path, "tall", &[("tall", tall.view())], false).unwrap();
    let cell = Array2::from_elem((1, 1), 2.0);
    slice_comparison(&path, "cell", &[("cell", cell.view())], true).unwrap();
    assert_eq!(decode(&path).width, slice_comparison_size(1).0);
    // A transposed (non-standard layout) view.
    slice_comparison(&path, "t", &[("t", tall.t())], false).unwrap();
    let extreme = Array2::from_shape_vec((1, 2), vec![-1e308, 1e308]).unwrap();
    slice_comparison(&path, "extreme", &[("e", extreme.view())], false).unwrap();
    assert_eq!(listing(&dir), ["log.png"]);
}

#[test]
fn slice_comparison_errors_name_the_file() {
    let dir = scratch("slices-err");
    let path = dir.join("s.png");
    let a = field(8, 8, 1.0);
    let b = field(8, 9, 1.0);
    let invalid = |panels: &[(&str, ndarray::ArrayView2<f64>)], log_abs: bool| {
        let err = slice_comparison(&path, "t", panels, log_abs).unwrap_err();
        assert!(matches!(err, PlotError::InvalidInput { .. }), "{err}");
        assert_names(&err, &path);
        err.to_string()
    };
    assert!(invalid(&[], false).contains("no panel"));
    let msg = invalid(&[("first", a.view()), ("second", b.view())], false);
    assert!(
        msg.contains("\"second\" is 8×9") && msg.contains("\"first\" is 8×8"),
        "{msg}"
    );
    let empty = Array2::<f64>::zeros((0, 4));
    assert!(invalid(&[("e", empty.view())], false).contains("empty"));
    let nan = Array2::from_elem((4, 4), f64::NAN);
    assert!(invalid(&[("n", nan.view())], false).contains("no finite value"));
    let zeros = Array2::<f64>::zeros((4, 4));
    assert!(invalid(&[("z", zeros.view())], true).contains("nonzero"));
    let many: Vec<_> = (0..=MAX_PANELS).map(|_| ("a", a.view())).collect();
    assert!(invalid(&many, false).contains("at most"));
    assert!(listing(&dir).is_empty());

    let missing = dir.join("missing").join("s.png");
    let err = slice_comparison(&missing, "t", &[("a", a.view())], false).unwrap_err();
    assert!(matches!(err, PlotError::Io { .. }), "{err}");
    assert_names(&err, &missing);
    assert!(listing(&dir).is_empty());
    // The error type is usable as a boxed std error.
    let boxed: Box<dyn std::error::Error> = Box::new(err);
    assert!(boxed.source().is_some());
}
