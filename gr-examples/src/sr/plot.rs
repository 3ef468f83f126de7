//! PNG plots of the super-resolution example: training curves and side-by-side slices.
//!
//! * [`training_curves`]: a line chart of several [`Series`] (e.g. "L_GR model",
//!   "L_GR baseline (interpolation)", "L1 model", "L1 baseline") with a legend, optionally
//!   on a logarithmic y axis, [`TRAINING_CURVES_SIZE`] pixels;
//! * [`slice_comparison`]: heatmaps of 2-D slices side by side (e.g. "H, interpolation" |
//!   "H, model" | "H, model + projection") on one shared colour scale (viridis), with a colour
//!   bar, [`slice_comparison_size`] pixels.
//!
//! Drawing uses `plotters`' in-memory bitmap backend and the image is encoded by `png`; no
//! system library is needed at build or run time. Text is drawn with DejaVu Sans, embedded in
//! the binary (`assets/fonts/DejaVuSans.ttf`, licence in `assets/fonts/LICENSE` beside it) and
//! registered with `plotters` as the `sans-serif` family on first use, so the plots look the
//! same on every machine whatever fonts it has installed.
//!
//! Writes are atomic, as in `gr_core::grtl`: the PNG goes to a temporary file in the
//! destination folder, which is synced to disk and then renamed over the destination, so an
//! interrupted write never leaves a truncated file behind (the temporary file is removed on
//! error).
//!
//! Bad input is an error, never a panic: every [`PlotError`] names the output file.

use std::io;
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use gr_core::GrError;

use ndarray::ArrayView2;
use plotters::coord::ranged1d::{AsRangedCoord, ValueFormatter};
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::register_font;

/// Size in pixels (width, height) of the image written by [`training_curves`].
pub const TRAINING_CURVES_SIZE: (u32, u32) = (1000, 600);

/// The largest magnitude on an axis or colour scale (`1 / AXIS_LIMIT` is the smallest on a
/// log axis): it keeps the spans of the axes finite. [`training_curves`] skips points beyond
/// it; [`slice_comparison`] clamps its colour scale to `±AXIS_LIMIT`.
pub const AXIS_LIMIT: f64 = 1e300;

/// The most panels [`slice_comparison`] draws in one image.
pub const MAX_PANELS: usize = 16;

/// Width of one heatmap panel of [`slice_comparison`], in pixels.
const PANEL_W: u32 = 360;
/// Height of a [`slice_comparison`] image below its title, in pixels.
const PANEL_H: u32 = 390;
/// Height of the title band of a [`slice_comparison`] image, in pixels.
const TITLE_H: u32 = 40;
/// Width of the colour-bar column of a [`slice_comparison`] image, in pixels.
const COLORBAR_W: u32 = 170;

/// Colour of cells with no value on the colour scale (non-finite, or zero under `log_abs`).
const MISSING: RGBColor = RGBColor(160, 160, 160);

/// Line colours of the series, in order (matplotlib's `tab10`), reused cyclically.
const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

/// DejaVu Sans 2.37, the font of all text in the plots.
static FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

/// An error of [`training_curves`] or [`slice_comparison`]; each names the output file.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// The data cannot be plotted (no series, no plottable point, mismatched slice shapes...).
    #[error("{path}: {message}")]
    InvalidInput {
        /// The output file.
        path: PathBuf,
        /// What is wrong with the input.
        message: String,
    },
    /// Creating, writing, syncing or renaming the file failed.
    #[error("{path}: {source}")]
    Io {
        /// The output file.
        path: PathBuf,
        /// The underlying error; its message names the temporary file where it concerns it.
        source: io::Error,
    },
    /// Drawing the plot failed (e.g. a text could not be laid out).
    #[error("{path}: drawing the plot failed: {message}")]
    Draw {
        /// The output file.
        path: PathBuf,
        /// The drawing library's message.
        message: String,
    },
    /// Encoding the image as PNG failed.
    #[error("{path}: PNG encoding failed: {source}")]
    Encode {
        /// The output file.
        path: PathBuf,
        /// The encoder's error.
        source: png::EncodingError,
    },
}

/// One curve of [`training_curves`]: a legend label and its `(x, y)` points, drawn in order.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// The legend entry.
    pub label: String,
    /// The points, joined by straight lines in the given order (typically `(epoch, loss)`).
    pub points: Vec<(f64, f64)>,
}

/// Writes a line chart of `series` to the PNG file `path`, [`TRAINING_CURVES_SIZE`] pixels,
/// with `title`, axis labels, and a legend of the series' labels.
///
/// With `log_y` the y axis is logarithmic. Points that cannot be drawn are skipped, and the
/// line is broken there (a gap shows where they were): points with a non-finite coordinate
/// or one beyond `±`[`AXIS_LIMIT`] and, with `log_y`, points with `y <= 0` (or `y` outside
/// `[1 / AXIS_LIMIT, AXIS_LIMIT]`). A point with no drawable neighbour is drawn as a dot. A
/// series with no drawable point still has its legend entry. The axes span the drawable points
/// (y with 5% of margin).
///
/// # Errors
/// [`PlotError::InvalidInput`] if `series` is empty or no series has a drawable point;
/// [`PlotError::Io`] if the file cannot be written (e.g. its folder does not exist);
/// [`PlotError::Draw`]/[`PlotError::Encode`] if rendering fails. On error no file is left at
/// `path` (an existing one is untouched).
pub fn training_curves(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
    log_y: bool,
) -> Result<(), PlotError> {
    let invalid = |message: String| PlotError::InvalidInput {
        path: path.to_path_buf(),
        message,
    };
    if series.is_empty() {
        return Err(invalid("no series to plot".into()));
    }
    let on_axis = |v: f64| v.abs() <= AXIS_LIMIT;
    let drawable = |&(x, y): &(f64, f64)| {
        on_axis(x) && on_axis(y) && (!log_y || (1.0 / AXIS_LIMIT..=AXIS_LIMIT).contains(&y))
    };
    let segments: Vec<Vec<Vec<(f64, f64)>>> = series
        .iter()
        .map(|s| {
            s.points
                .split(|p| !drawable(p))
                .filter(|seg| !seg.is_empty())
                .map(<[_]>::to_vec)
                .collect()
        })
        .collect();
    let all = || segments.iter().flatten().flatten();
    let Some((x_lo, x_hi, y_lo, y_hi)) = all().fold(None, |acc, &(x, y)| match acc {
        None => Some((x, x, y, y)),
        Some((a, b, c, d)) => Some((
            f64::min(a, x),
            f64::max(b, x),
            f64::min(c, y),
            f64::max(d, y),
        )),
    }) else {
        return Err(invalid(if log_y {
            format!("no point with |x| <= {AXIS_LIMIT:e} and y in [{:e}, {AXIS_LIMIT:e}] to plot on a log scale", 1.0 / AXIS_LIMIT)
        } else {
            format!("no point with finite coordinates (|x|, |y| <= {AXIS_LIMIT:e}) to plot")
        }));
    };
    let x_range = padded(x_lo, x_hi, 0.0);
    let curves = Curves {
        title,
        x_label,
        y_label,
        labels: series.iter().map(|s| s.label.as_str()).collect(),
        segments: &segments,
    };
    let (w, h) = TRAINING_CURVES_SIZE;
    let pixels = render(path, (w, h), |root| {
        if log_y {
            let r = padded(y_lo.log10(), y_hi.log10(), 0.05);
            let max_exp = AXIS_LIMIT.log10();
            let (lo, hi) = (r.start.max(-max_exp), r.end.min(max_exp));
            let y = (10f64.powf(lo)..10f64.powf(hi)).log_scale();
            draw_curves(root, &curves, x_range.clone(), y)
        } else {
            draw_curves(root, &curves, x_range.clone(), padded(y_lo, y_hi, 0.05))
        }
    })?;
    write_png(path, (w, h), &pixels)
}

/// Size in pixels (width, height) of the image that [`slice_comparison`] writes for
/// `n_panels` panels (at most [`MAX_PANELS`]): 360 pixels per panel plus 170 for the colour
/// bar, by 430 pixels.
pub fn slice_comparison_size(n_panels: usize) -> (u32, u32) {
    let n = n_panels.min(MAX_PANELS) as u32;
    (n * PANEL_W + COLORBAR_W, TITLE_H + PANEL_H)
}

/// Writes heatmaps of the 2-D slices `panels` side by side to the PNG file `path`,
/// [`slice_comparison_size`]`(panels.len())` pixels, under `title`, each panel under its name,
/// with one colour scale (viridis) shared by all panels and a colour bar on the right.
///
/// Element `a[[i, j]]` of a slice is the cell at column `i` (x, left to right) and row `j`
/// (y, bottom to top); each panel keeps the aspect ratio of its slice. The colour scale spans
/// the minimum and maximum over all panels of the value, or with `log_abs` of
/// `log10 |value|` (within `±`[`AXIS_LIMIT`]; values beyond have the end colours). Cells without a value on the scale (non-finite, or zero with `log_abs`)
/// are grey.
///
/// # Errors
/// [`PlotError::InvalidInput`] if `panels` is empty or has more than [`MAX_PANELS`] panels,
/// if a slice is empty, if the slices differ in shape, or if no cell has a value on the scale;
/// [`PlotError::Io`] if the file cannot be written (e.g. its folder does not exist);
/// [`PlotError::Draw`]/[`PlotError::Encode`] if rendering fails. On error no file is left at
/// `path` (an existing one is untouched).
pub fn slice_comparison(
    path: &Path,
    title: &str,
    panels: &[(&str, ArrayView2<f64>)],
    log_abs: bool,
) -> Result<(), PlotError> {
    let invalid = |message: String| PlotError::InvalidInput {
        path: path.to_path_buf(),
        message,
    };
    let Some((first_name, first)) = panels.first() else {
        return Err(invalid("no panel to plot".into()));
    };
    if panels.len() > MAX_PANELS {
        return Err(invalid(format!(
            "{} panels, at most {MAX_PANELS} fit in one image",
            panels.len()
        )));
    }
    let shape = first.dim();
    for (name, a) in panels {
        if a.is_empty() {
            return Err(invalid(format!(
                "panel \"{name}\" is empty ({}×{})",
                a.nrows(),
                a.ncols()
            )));
        }
        if a.dim() != shape {
            return Err(invalid(format!(
                "panel \"{name}\" is {}×{} but panel \"{first_name}\" is {}×{}",
                a.nrows(),
                a.ncols(),
                shape.0,
                shape.1
            )));
        }
    }
    let scale = |v: f64| {
        let s = if log_abs { v.abs().log10() } else { v };
        s.is_finite().then_some(s)
    };
    let Some((lo, hi)) = panels
        .iter()
        .flat_map(|(_, a)| a.iter())
        .filter_map(|&v| scale(v))
        .fold(None, |acc, s| match acc {
            None => Some((s, s)),
            Some((lo, hi)) => Some((f64::min(lo, s), f64::max(hi, s))),
        })
    else {
        return Err(invalid(if log_abs {
            "no finite nonzero value to plot on a log10 |value| scale".into()
        } else {
            "no finite value to plot".into()
        }));
    };
    let range = padded(lo, hi, 0.0);
    let size = slice_comparison_size(panels.len());
    let pixels = render(path, size, |root| {
        let body = root.titled(title, ("sans-serif", 24))?;
        let (maps, bar) = body.split_horizontally(PANEL_W * panels.len() as u32);
        let mut rows = 0..0;
        for ((name, a), area) in panels.iter().zip(maps.split_evenly((1, panels.len()))) {
            rows = draw_heatmap(root, &area, name, a, &scale, &range)?;
        }
        let bar_label = if log_abs { "log10 |value|" } else { "value" };
        draw_colorbar(root, &bar, rows, bar_label, &range)
    })?;
    write_png(path, size, &pixels)
}

/// The inputs of [`draw_curves`] other than the axes.
struct Curves<'a> {
    title: &'a str,
    x_label: &'a str,
    y_label: &'a str,
    labels: Vec<&'a str>,
    /// Per series, its runs of consecutive drawable points.
    segments: &'a [Vec<Vec<(f64, f64)>>],
}

/// Draws the chart of [`training_curves`] on `root`, with the x axis `x` and the y axis `y`
/// (linear or logarithmic).
fn draw_curves<DB, Y>(
    root: &DrawingArea<DB, Shift>,
    c: &Curves,
    x: Range<f64>,
    y: Y,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>>
where
    DB: DrawingBackend,
    Y: AsRangedCoord<Value = f64>,
    Y::CoordDescType: ValueFormatter<f64>,
{
    let mut chart = ChartBuilder::on(root)
        .caption(c.title, ("sans-serif", 26))
        .margin(15)
        .x_label_area_size(50)
        .y_label_area_size(80)
        .build_cartesian_2d(x, y)?;
    chart
        .configure_mesh()
        .x_desc(c.x_label)
        .y_desc(c.y_label)
        .x_label_formatter(&|v| tick(*v))
        .y_label_formatter(&|v| tick(*v))
        .label_style(("sans-serif", 15))
        .axis_desc_style(("sans-serif", 18))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()?;
    for (k, (label, segments)) in c.labels.iter().zip(c.segments).enumerate() {
        let color = PALETTE[k % PALETTE.len()];
        let line = color.stroke_width(2);
        chart
            .draw_series(
                segments
                    .iter()
                    .map(|seg| PathElement::new(seg.clone(), line)),
            )?
            .label(*label)
            .legend(move |(px, py)| PathElement::new(vec![(px, py), (px + 24, py)], line));
        chart.draw_series(
            segments
                .iter()
                .filter(|seg| seg.len() == 1)
                .map(|seg| Circle::new(seg[0], 3, color.filled())),
        )?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .label_font(("sans-serif", 15))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()?;
    Ok(())
}

/// Draws panel `name` of [`slice_comparison`]: the heatmap of `a` in `area`, coloured by
/// `scale` on `range`, keeping the aspect ratio of `a`. `root` is the whole image (the pixels
/// are drawn in its coordinates). Returns the pixel rows of the heatmap.
fn draw_heatmap<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    area: &DrawingArea<DB, Shift>,
    name: &str,
    a: &ArrayView2<f64>,
    scale: &dyn Fn(f64) -> Option<f64>,
    range: &Range<f64>,
) -> Result<Range<i32>, DrawingAreaErrorKind<DB::ErrorType>> {
    const LEFT: u32 = 45;
    const BOTTOM: u32 = 30;
    const MARGIN: u32 = 12;
    let area = area.titled(name, ("sans-serif", 18))?;
    let (nx, ny) = a.dim();
    let (w, h) = area.dim_in_pixel();
    let avail_w = f64::from(w.saturating_sub(LEFT + 2 * MARGIN).max(1));
    let avail_h = f64::from(h.saturating_sub(BOTTOM + 2 * MARGIN).max(1));
    let cell = (avail_w / nx as f64).min(avail_h / ny as f64);
    let pad_x = ((avail_w - cell * nx as f64) / 2.0) as u32;
    let pad_y = ((avail_h - cell * ny as f64) / 2.0) as u32;
    let area = area.margin(
        MARGIN + pad_y,
        MARGIN + pad_y,
        MARGIN + pad_x,
        MARGIN + pad_x,
    );
    let mut chart = ChartBuilder::on(&area)
        .x_label_area_size(BOTTOM)
        .y_label_area_size(LEFT)
        .build_cartesian_2d(0..nx, 0..ny)?;
    let (xs, ys) = chart.plotting_area().get_pixel_range();
    let (pw, ph) = (f64::from(xs.end - xs.start), f64::from(ys.end - ys.start));
    for py in ys.clone() {
        let j = (((f64::from(ys.end - py) - 0.5) / ph * ny as f64) as usize).min(ny - 1);
        for px in xs.clone() {
            let i = (((f64::from(px - xs.start) + 0.5) / pw * nx as f64) as usize).min(nx - 1);
            let color = scale(a[[i, j]]).map_or(MISSING, |s| viridis(s, range));
            root.draw_pixel((px, py), &color)?;
        }
    }
    chart
        .configure_mesh()
        .disable_mesh()
        .label_style(("sans-serif", 13))
        .draw()?;
    Ok(ys)
}

/// Draws the colour bar of [`slice_comparison`] for `range` in `area`, level with the heatmaps
/// (on the pixel rows `rows`), with tick labels and the axis label `label`. `root` is the
/// whole image.
fn draw_colorbar<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    area: &DrawingArea<DB, Shift>,
    rows: Range<i32>,
    label: &str,
    range: &Range<f64>,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let (_, own) = area.get_pixel_range();
    let top = (rows.start - own.start).max(0);
    let bottom = (own.end - rows.end).max(0);
    let area = area.margin(top, bottom, 16, 12);
    let mut chart = ChartBuilder::on(&area)
        .set_label_area_size(LabelAreaPosition::Right, 80)
        .build_cartesian_2d(0.0..1.0, range.clone())?;
    let (xs, ys) = chart.plotting_area().get_pixel_range();
    let ph = f64::from(ys.end - ys.start);
    for py in ys.clone() {
        let t = (f64::from(ys.end - py) - 0.5) / ph;
        let color = viridis(range.start + t * (range.end - range.start), range);
        for px in xs.clone() {
            root.draw_pixel((px, py), &color)?;
        }
    }
    chart
        .configure_mesh()
        .disable_mesh()
        .disable_x_axis()
        .y_desc(label)
        .label_style(("sans-serif", 13))
        .axis_desc_style(("sans-serif", 15))
        .y_label_formatter(&|v| tick(*v))
        .draw()?;
    Ok(())
}

/// The viridis colour of `v` on `range` (clamped to it; a degenerate position is the middle).
fn viridis(v: f64, range: &Range<f64>) -> RGBColor {
    let t = (v - range.start) / (range.end - range.start);
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.5
    };
    ViridisRGB::get_color(t)
}

/// `lo..hi` widened by `frac` of its span on each side; a single value `v` gives a span of
/// `max(|v| / 10, 1)` around it. The result is clamped to `±AXIS_LIMIT`.
fn padded(lo: f64, hi: f64, frac: f64) -> Range<f64> {
    let lo = lo.clamp(-AXIS_LIMIT, AXIS_LIMIT);
    let hi = hi.clamp(-AXIS_LIMIT, AXIS_LIMIT);
    let (lo, hi) = if hi > lo {
        let pad = (hi - lo) * frac;
        (lo - pad, hi + pad)
    } else {
        let half = (lo.abs() / 20.0).max(0.5);
        (lo - half, hi + half)
    };
    lo.max(-AXIS_LIMIT)..hi.min(AXIS_LIMIT)
}

/// A short tick label: plain decimals for magnitudes in [1e-3, 1e5), else `1.5e-7` style.
fn tick(v: f64) -> String {
    let a = v.abs();
    if a == 0.0 || !a.is_finite() {
        return format!("{v}");
    }
    if (1e-3..1e5).contains(&a) {
        let decimals = (3 - a.log10().floor() as i32).clamp(0, 6) as usize;
        let s = format!("{v:.decimals$}");
        if s.contains('.') {
            s.trim_end_matches('0').trim_end_matches('.').to_string()
        } else {
            s
        }
    } else {
        let s = format!("{v:.2e}");
        let (mantissa, exponent) = s.split_once('e').unwrap_or((&s, "0"));
        let mantissa = mantissa.trim_end_matches('0').trim_end_matches('.');
        format!("{mantissa}e{exponent}")
    }
}

/// Registers the embedded font as `sans-serif` (once per process).
fn ensure_font(path: &Path) -> Result<(), PlotError> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    if *REGISTERED.get_or_init(|| register_font("sans-serif", FontStyle::Normal, FONT).is_ok()) {
        Ok(())
    } else {
        Err(PlotError::Draw {
            path: path.to_path_buf(),
            message: "the embedded font DejaVuSans.ttf cannot be parsed".into(),
        })
    }
}

/// The error type of `plotters`' bitmap backend.
type BitmapError = <BitMapBackend<'static> as DrawingBackend>::ErrorType;

/// Renders an image of `size` pixels on white with `draw`, returning its RGB bytes.
fn render<F>(path: &Path, size: (u32, u32), draw: F) -> Result<Vec<u8>, PlotError>
where
    F: FnOnce(&DrawingArea<BitMapBackend, Shift>) -> Result<(), DrawingAreaErrorKind<BitmapError>>,
{
    ensure_font(path)?;
    let mut pixels = vec![0u8; size.0 as usize * size.1 as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut pixels, size).into_drawing_area();
        root.fill(&WHITE)
            .and_then(|()| draw(&root))
            .and_then(|()| root.present())
            .map_err(|e| PlotError::Draw {
                path: path.to_path_buf(),
                message: e.to_string(),
            })?;
    }
    Ok(pixels)
}

/// Encodes the RGB bytes `pixels` of an image of `size` pixels as PNG and writes it
/// atomically to `path` ([`gr_core::grtl::write_bytes_atomic`]: a temporary file in the
/// folder, synced, renamed; on error no file is left and an existing one is untouched).
fn write_png(path: &Path, size: (u32, u32), pixels: &[u8]) -> Result<(), PlotError> {
    let encode = |source| PlotError::Encode {
        path: path.to_path_buf(),
        source,
    };
    let mut bytes = Vec::new();
    {
        let mut encoder = png::Encoder::new(&mut bytes, size.0, size.1);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        let mut writer = encoder.write_header().map_err(encode)?;
        writer.write_image_data(pixels).map_err(encode)?;
        writer.finish().map_err(encode)?;
    }
    gr_core::grtl::write_bytes_atomic(path, &bytes).map_err(|e| match e {
        GrError::Io { path, source } => PlotError::Io { path, source },
        other => PlotError::Io {
            path: path.to_path_buf(),
            source: io::Error::other(other.to_string()),
        },
    })
}
