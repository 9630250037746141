//! Figures: line plots and heat maps, each written as a PNG and an SVG.
//!
//! Two entry points, both taking a *stem* (a path without extension) and writing
//! `<stem>.png` and `<stem>.svg`, creating parent directories as needed:
//!
//! * [`write_line_figure`] draws a [`Figure`]: a `rows × cols` grid of [`Panel`]s, each with
//!   one or more [`Series`] (a line with optional symmetric error bars), a legend, axis labels
//!   and optionally logarithmic axes, under an overall title and an optional note line (used
//!   to state a reduced scale, e.g. `"reduced scale: 100 episodes/epoch (scale 0.01)"`).
//! * [`write_heatmaps`] draws a grid of [`HeatMap`]s (`values[y][x]`, `y = 0` at the bottom)
//!   with one colour scale shared by all maps (viridis, from the minimum to the maximum over
//!   all maps) and a colour bar with numeric labels.
//!
//! Both formats come from the same drawing code (generic over the plotters
//! [`DrawingBackend`]), so the PNG and the SVG show the same figure. Images are 1200 px wide
//! and about 450 px tall per row of panels. Text is rendered with DejaVu Sans, embedded in
//! the binary (see `assets/DejaVuSans-LICENSE.txt`), so no system fonts are needed.
//!
//! # Values that cannot be drawn
//!
//! * In line plots, a point whose `x` or `y` is NaN, or which is ≤ 0 on a logarithmic axis,
//!   is skipped and the line is broken there (no line is drawn across the gap). So is a finite
//!   value of magnitude above 1e300 (the axis range could not be padded without overflow).
//! * A `y` of `+∞` (e.g. "never relearnt") is drawn as an upward triangle (▲) in a band at the
//!   top of the panel, and `−∞` (on a linear y axis) as a downward triangle (▼) in a band at
//!   the bottom; the series' legend entry then says so, e.g. `"cascade (▲ = +∞)"`. The
//!   bands are added to the axis range only when such values exist.
//! * An error bar is drawn only where the point, the error and `y + err` are finite and the
//!   error is ≥ 0; on a logarithmic y axis a bar whose lower end is ≤ 0 is cut at the bottom of
//!   the panel.
//! * A panel with nothing drawable says "no finite data" in its middle.
//! * In heat maps, non-finite cells are drawn light grey and left out of the colour scale.
//!
//! Structurally empty input — no panels, a panel without series, a series without points,
//! mismatched lengths, a grid too small for the panels, an empty or ragged heat map — is an
//! [`Error::Run`] naming the offending item, never a panic.

use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::coord::ranged1d::{AsRangedCoord, ValueFormatter};
use plotters::prelude::*;
use plotters::style::FontStyle;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use crate::error::{Error, Result};
use crate::run::rundir;

/// Width of every figure, in pixels.
const WIDTH: u32 = 1200;
/// Height of one row of panels, in pixels.
const ROW_HEIGHT: u32 = 450;
/// Height of the overall title band.
const TITLE_HEIGHT: u32 = 44;
/// Height of the note line, when there is one.
const NOTE_HEIGHT: u32 = 26;
/// Width of the colour-bar strip on the right of a heat-map figure.
const COLOUR_BAR_WIDTH: u32 = 120;
/// The font family every text element uses (registered from the embedded DejaVu Sans).
const FONT: &str = "sans-serif";

/// The embedded font (DejaVu Sans; licence in `assets/DejaVuSans-LICENSE.txt`).
static FONT_BYTES: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");

/// Series colours: the Tableau-10 palette; series `i` gets colour `i % 10` on every panel.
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

/// Colour of non-finite heat-map cells.
const MISSING_CELL: RGBColor = RGBColor(210, 210, 210);

/// One line on a panel, with optional symmetric error bars (e.g. ±1 s.d.).
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// The legend text.
    pub label: String,
    /// The x coordinates.
    pub x: Vec<f64>,
    /// The y coordinates, one per `x`; non-finite values are allowed (see the module docs).
    pub y: Vec<f64>,
    /// Half-lengths of vertical error bars, one per point, drawn as `y ± err`.
    pub err: Option<Vec<f64>>,
}

/// One subplot.
#[derive(Debug, Clone, PartialEq)]
pub struct Panel {
    /// The title above the panel.
    pub title: String,
    /// The x-axis label.
    pub x_label: String,
    /// The y-axis label.
    pub y_label: String,
    /// The lines; series `i` gets colour `i` (the same on every panel).
    pub series: Vec<Series>,
    /// Whether the x axis is logarithmic (points with `x ≤ 0` are skipped).
    pub log_x: bool,
    /// Whether the y axis is logarithmic (points with `y ≤ 0` are skipped).
    pub log_y: bool,
}

/// A figure: a grid of panels with an overall title and an optional note line (used to state
/// a reduced scale, e.g. "reduced scale: 100 episodes/epoch (scale 0.01)").
#[derive(Debug, Clone, PartialEq)]
pub struct Figure {
    /// The overall title.
    pub title: String,
    /// A line under the title, e.g. the scale the run was made at.
    pub note: Option<String>,
    /// Rows of panels.
    pub rows: usize,
    /// Columns of panels.
    pub cols: usize,
    /// The panels, filled row by row; at most `rows * cols`.
    pub panels: Vec<Panel>,
}

/// A heat map of a 2-D grid of values: `values[y][x]`, y = 0 at the bottom.
#[derive(Debug, Clone, PartialEq)]
pub struct HeatMap {
    /// The title above the map.
    pub title: String,
    /// The cell values, `values[y][x]`; every row must have the same length.
    /// Non-finite cells are drawn grey.
    pub values: Vec<Vec<f64>>,
}

/// "1 seed", "3 seeds": the seed count as figure titles write it.
pub fn seeds(n: usize) -> String {
    if n == 1 {
        "1 seed".into()
    } else {
        format!("{n} seeds")
    }
}

/// Writes `<stem>.png` and `<stem>.svg` (stem is a path without extension). Creates parent
/// dirs.
///
/// The figure is 1200 px wide and about 450 px tall per row of panels. See the module docs
/// for how non-finite values, log axes and error bars are drawn.
///
/// # Errors
///
/// [`Error::Run`] if the figure is structurally empty or inconsistent (no panels, more panels
/// than `rows * cols`, a panel without series, a series without points or with `x`, `y` and
/// `err` of different lengths) or if drawing fails; [`Error::Io`] if the directory cannot be
/// created.
pub fn write_line_figure(stem: &Path, fig: &Figure) -> Result<()> {
    validate_figure(fig)?;
    let height = header_height(fig.note.is_some()) + ROW_HEIGHT * fig.rows as u32;
    write_both(stem, (WIDTH, height), &LineFigureDrawer(fig))
}

/// Writes `<stem>.png` and `<stem>.svg`: heat maps in a rows×cols grid with a shared colour
/// scale (min..max over all maps) and a colour bar with numeric labels, axes labelled X and Y
/// with cell coordinates, overall title and optional note.
///
/// # Errors
///
/// [`Error::Run`] if there are no maps, more maps than `rows * cols`, a map is empty or ragged
/// (rows of different lengths), or drawing fails; [`Error::Io`] if the directory cannot be
/// created.
pub fn write_heatmaps(
    stem: &Path,
    title: &str,
    note: Option<&str>,
    rows: usize,
    cols: usize,
    maps: &[HeatMap],
) -> Result<()> {
    validate_heatmaps(title, rows, cols, maps)?;
    let height = header_height(note.is_some()) + ROW_HEIGHT * rows as u32;
    let drawer = HeatMapsDrawer {
        title,
        note,
        rows,
        cols,
        maps,
    };
    write_both(stem, (WIDTH, height), &drawer)
}

// ---------------------------------------------------------------------------------------------
// Files, fonts and errors.

/// The plotters error type for a drawing area over `DB`.
type DrawResult<DB> =
    std::result::Result<(), DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;

/// Something that draws a whole figure onto any backend's root area.
///
/// A trait rather than a closure because the drawing must be generic over the backend, so
/// that the PNG and the SVG come from the same code.
trait Drawer {
    /// Draws onto `root`.
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB>;
}

/// Draws a [`Figure`].
struct LineFigureDrawer<'a>(&'a Figure);

impl Drawer for LineFigureDrawer<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        draw_line_figure(root, self.0)
    }
}

/// Draws a grid of [`HeatMap`]s.
struct HeatMapsDrawer<'a> {
    title: &'a str,
    note: Option<&'a str>,
    rows: usize,
    cols: usize,
    maps: &'a [HeatMap],
}

impl Drawer for HeatMapsDrawer<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        draw_heatmaps(root, self.title, self.note, self.rows, self.cols, self.maps)
    }
}

/// Registers the embedded font with plotters, once per process.
fn ensure_font() -> Result<()> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        plotters::style::register_font(FONT, FontStyle::Normal, FONT_BYTES).is_ok()
    });
    if ok {
        Ok(())
    } else {
        Err(Error::Run(
            "plot: the embedded font assets/DejaVuSans.ttf could not be loaded".into(),
        ))
    }
}

/// `<stem>.<ext>`, appending rather than replacing (a stem may contain dots, e.g. `scale_0.01`).
fn with_ext(stem: &Path, ext: &str) -> PathBuf {
    let mut s = stem.as_os_str().to_owned();
    s.push(".");
    s.push(ext);
    PathBuf::from(s)
}

/// Height of the title band plus the note line.
fn header_height(has_note: bool) -> u32 {
    TITLE_HEIGHT + if has_note { NOTE_HEIGHT } else { 0 }
}

/// A plotting failure at `path`, as the crate's error.
fn plot_error(path: &Path, e: impl std::fmt::Display) -> Error {
    Error::Run(format!(
        "{}: drawing the figure failed: {e}",
        path.display()
    ))
}

/// Draws the same figure with the bitmap and the SVG backend.
fn write_both(stem: &Path, size: (u32, u32), draw: &impl Drawer) -> Result<()> {
    ensure_font()?;
    if let Some(dir) = stem.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    }

    // The bitmap backend writes the file itself and reports I/O failures only as its own
    // error type; creating the file first turns the usual ones into a proper `Error::Io`.
    // It is drawn under a temporary name (ending in `.png`, which picks the encoder) and
    // renamed, so a kill never leaves a partial figure in place of a good one.
    let png = with_ext(stem, "png");
    let png_tmp = with_ext(&rundir::temp_sibling(&png), "png");
    let drawn = (|| {
        std::fs::File::create(&png_tmp).map_err(|e| Error::io(&png, e))?;
        let root = BitMapBackend::new(&png_tmp, size).into_drawing_area();
        draw.draw(&root).map_err(|e| plot_error(&png, e))?;
        root.present().map_err(|e| plot_error(&png, e))
    })();
    if let Err(e) = drawn {
        let _ = std::fs::remove_file(&png_tmp);
        return Err(e);
    }
    rundir::rename_over(&png_tmp, &png)?;

    let svg = with_ext(stem, "svg");
    let mut text = String::new();
    {
        let root = SVGBackend::with_string(&mut text, size).into_drawing_area();
        draw.draw(&root).map_err(|e| plot_error(&svg, e))?;
        root.present().map_err(|e| plot_error(&svg, e))?;
    }
    rundir::write_atomic(&svg, text.as_bytes())
}

/// Fills `root` white, draws the title (and note) at the top and returns the area below.
fn draw_header<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    note: Option<&str>,
) -> std::result::Result<DrawingArea<DB, Shift>, DrawingAreaErrorKind<DB::ErrorType>> {
    root.fill(&WHITE)?;
    let centre = Pos::new(HPos::Center, VPos::Center);
    let x = (root.dim_in_pixel().0 / 2) as i32;
    let title_style = TextStyle::from((FONT, 26).into_font()).pos(centre);
    root.draw(&Text::new(title, (x, TITLE_HEIGHT as i32 / 2), title_style))?;
    if let Some(note) = note {
        let note_style = TextStyle::from((FONT, 16).into_font())
            .color(&RGBColor(80, 80, 80))
            .pos(centre);
        let y = (TITLE_HEIGHT + NOTE_HEIGHT / 2) as i32 - 4;
        root.draw(&Text::new(note, (x, y), note_style))?;
    }
    let (_, body) = root.split_vertically(header_height(note.is_some()) as i32);
    Ok(body)
}

/// A tick label: at most four significant digits, trailing zeros trimmed, scientific notation
/// for very large or very small magnitudes; values within `span * 1e-9` of zero print as `0`.
fn fmt_tick(v: f64, span: f64) -> String {
    if !v.is_finite() {
        return format!("{v}");
    }
    let a = v.abs();
    if a == 0.0 || a < span.abs() * 1e-9 {
        return "0".into();
    }
    if !(1e-3..1e5).contains(&a) {
        let s = format!("{v:.2e}");
        return match s.split_once('e') {
            Some((m, e)) => format!("{}e{e}", trim_zeros(m)),
            None => s,
        };
    }
    let decimals = (3 - a.log10().floor() as i32).clamp(0, 6) as usize;
    trim_zeros(&format!("{v:.decimals$}")).to_string()
}

/// `"1.500"` → `"1.5"`, `"2.000"` → `"2"`; strings without a decimal point are unchanged.
fn trim_zeros(s: &str) -> &str {
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.')
    } else {
        s
    }
}

// ---------------------------------------------------------------------------------------------
// Line figures.

/// Checks that `fig` has something to draw and consistent lengths.
fn validate_figure(fig: &Figure) -> Result<()> {
    let name = if fig.title.is_empty() {
        "figure".to_string()
    } else {
        format!("figure {:?}", fig.title)
    };
    check_grid(&name, fig.rows, fig.cols, fig.panels.len(), "panels")?;
    for (p, panel) in fig.panels.iter().enumerate() {
        let pname = format!("{name}: panel {p} ({:?})", panel.title);
        if panel.series.is_empty() {
            return Err(Error::Run(format!("{pname}: has no series to plot")));
        }
        for (s, series) in panel.series.iter().enumerate() {
            let sname = format!("{pname}: series {s} ({:?})", series.label);
            if series.x.is_empty() {
                return Err(Error::Run(format!("{sname}: has no points")));
            }
            if series.x.len() != series.y.len() {
                return Err(Error::Run(format!(
                    "{sname}: x has {} values but y has {}",
                    series.x.len(),
                    series.y.len()
                )));
            }
            if let Some(err) = &series.err
                && err.len() != series.x.len()
            {
                return Err(Error::Run(format!(
                    "{sname}: x has {} values but err has {}",
                    series.x.len(),
                    err.len()
                )));
            }
        }
    }
    Ok(())
}

/// Checks a `rows × cols` grid for `n` items called `what`.
fn check_grid(name: &str, rows: usize, cols: usize, n: usize, what: &str) -> Result<()> {
    if n == 0 {
        return Err(Error::Run(format!("{name}: has no {what} to plot")));
    }
    if rows == 0 || cols == 0 || rows > 64 || cols > 64 {
        return Err(Error::Run(format!(
            "{name}: a grid of {rows}×{cols} {what} is not drawable (expected 1 to 64 each way)"
        )));
    }
    if n > rows * cols {
        return Err(Error::Run(format!(
            "{name}: {n} {what} do not fit a grid of {rows}×{cols}"
        )));
    }
    Ok(())
}

/// Draws a whole line figure.
fn draw_line_figure<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    fig: &Figure,
) -> DrawResult<DB> {
    let body = draw_header(root, &fig.title, fig.note.as_deref())?;
    for (area, panel) in body
        .split_evenly((fig.rows, fig.cols))
        .iter()
        .zip(&fig.panels)
    {
        draw_panel(area, panel)?;
    }
    Ok(())
}

/// Pixel sizes of a line panel's furniture (also used to estimate the legend's footprint).
const PANEL_MARGIN: u32 = 8;
const PANEL_MARGIN_RIGHT: u32 = 18;
const PANEL_TITLE_FONT: u32 = 18;
const PANEL_CAPTION: u32 = 30;
const X_LABEL_AREA: u32 = 46;
const Y_LABEL_AREA: u32 = 72;
const LEGEND_MARGIN: u32 = 8;
const LEGEND_KEY: u32 = 26;
const LEGEND_FONT: u32 = 13;

/// The largest magnitude drawn; beyond it padding the axis range could overflow.
const MAX_MAGNITUDE: f64 = 1e300;

/// Whether `v` can be placed on an axis (finite and at most [`MAX_MAGNITUDE`] in size, and
/// positive on a log axis).
fn placeable(v: f64, log: bool) -> bool {
    v.is_finite() && v.abs() <= MAX_MAGNITUDE && (!log || v > 0.0)
}

/// Axis space: `log10(v)` on a log axis, `v` otherwise.
fn to_axis(v: f64, log: bool) -> f64 {
    if log { v.log10() } else { v }
}

/// Inverse of [`to_axis`].
fn from_axis(t: f64, log: bool) -> f64 {
    if log { 10f64.powf(t) } else { t }
}

/// Running min/max in axis space.
#[derive(Default, Clone, Copy)]
struct Extent(Option<(f64, f64)>);

impl Extent {
    fn add(&mut self, t: f64) {
        self.0 = Some(match self.0 {
            None => (t, t),
            Some((lo, hi)) => (lo.min(t), hi.max(t)),
        });
    }

    /// A non-degenerate `(lo, hi)`; `(0, 1)` when empty.
    fn bounds(self) -> (f64, f64) {
        match self.0 {
            None => (0.0, 1.0),
            Some((lo, hi)) if hi > lo => (lo, hi),
            Some((v, _)) => {
                let half = if v == 0.0 { 0.5 } else { v.abs() * 0.1 };
                (v - half, v + half)
            }
        }
    }
}

/// One series reduced to what gets drawn, in data coordinates.
struct PreparedSeries {
    /// Runs of consecutive drawable points; a line is drawn through each run of two or more.
    segments: Vec<Vec<(f64, f64)>>,
    /// Error bars: `(x, low, high)`.
    bars: Vec<(f64, f64, f64)>,
    /// x of points with `y = +∞`.
    pos_inf: Vec<f64>,
    /// x of points with `y = −∞` (linear y only).
    neg_inf: Vec<f64>,
    /// The legend text.
    label: String,
}

/// A panel reduced to what gets drawn.
struct PreparedPanel {
    series: Vec<PreparedSeries>,
    /// Axis ranges in data coordinates.
    x: Range<f64>,
    y: Range<f64>,
    /// Spans in axis space (for tick formatting).
    x_span: f64,
    y_span: f64,
    /// Where the ±∞ markers go, in data coordinates.
    y_pos_inf: f64,
    y_neg_inf: f64,
    /// Whether anything at all is drawn.
    empty: bool,
    /// Where the legend covers the fewest points.
    legend: SeriesLabelPosition,
}

impl PreparedPanel {
    /// Prepares `panel` for a panel area of `area_px` pixels.
    fn new(panel: &Panel, area_px: (u32, u32)) -> Self {
        let (lx, ly) = (panel.log_x, panel.log_y);
        let mut xe = Extent::default();
        let mut ye = Extent::default();
        let mut any_pos_inf = false;
        let mut any_neg_inf = false;
        let mut series = Vec::with_capacity(panel.series.len());
        for s in &panel.series {
            let mut p = PreparedSeries {
                segments: vec![],
                bars: vec![],
                pos_inf: vec![],
                neg_inf: vec![],
                label: s.label.clone(),
            };
            let mut run: Vec<(f64, f64)> = vec![];
            for (i, (&x, &y)) in s.x.iter().zip(&s.y).enumerate() {
                if !placeable(x, lx) {
                    p.segments
                        .extend((!run.is_empty()).then(|| std::mem::take(&mut run)));
                    continue;
                }
                if placeable(y, ly) {
                    xe.add(to_axis(x, lx));
                    ye.add(to_axis(y, ly));
                    run.push((x, y));
                    let e = s.err.as_ref().map_or(f64::NAN, |e| e[i]);
                    let hi = y + e;
                    if e >= 0.0 && placeable(hi, ly) {
                        ye.add(to_axis(hi, ly));
                        let lo = y - e;
                        if placeable(lo, ly) {
                            ye.add(to_axis(lo, ly));
                        }
                        // A log-axis lower end ≤ 0 is fixed up to the panel bottom below.
                        p.bars.push((x, lo, hi));
                    }
                    continue;
                }
                p.segments
                    .extend((!run.is_empty()).then(|| std::mem::take(&mut run)));
                if y == f64::INFINITY {
                    xe.add(to_axis(x, lx));
                    p.pos_inf.push(x);
                } else if y == f64::NEG_INFINITY && !ly {
                    xe.add(to_axis(x, lx));
                    p.neg_inf.push(x);
                }
            }
            p.segments.extend((!run.is_empty()).then_some(run));
            let marks = match (p.pos_inf.is_empty(), p.neg_inf.is_empty()) {
                (false, false) => " (▲ = +∞, ▼ = −∞)",
                (false, true) => " (▲ = +∞)",
                (true, false) => " (▼ = −∞)",
                (true, true) => "",
            };
            p.label.push_str(marks);
            any_pos_inf |= !p.pos_inf.is_empty();
            any_neg_inf |= !p.neg_inf.is_empty();
            series.push(p);
        }

        let empty = xe.0.is_none();
        let (x0, x1) = xe.bounds();
        let (y0, y1) = ye.bounds();
        let (xs, ys) = (x1 - x0, y1 - y0);
        let (x0, x1) = (x0 - 0.02 * xs, x1 + 0.02 * xs);
        let top = y1 + 0.05 * ys;
        let bottom = y0 - 0.05 * ys;
        let (y_pos_inf, top) = if any_pos_inf {
            (top + 0.05 * ys, top + 0.1 * ys)
        } else {
            (top, top)
        };
        let (y_neg_inf, bottom) = if any_neg_inf {
            (bottom - 0.05 * ys, bottom - 0.1 * ys)
        } else {
            (bottom, bottom)
        };

        let y_range = from_axis(bottom, ly)..from_axis(top, ly);
        for s in &mut series {
            for bar in &mut s.bars {
                if !placeable(bar.1, ly) {
                    bar.1 = y_range.start;
                }
            }
        }
        let legend = legend_position(
            &series,
            (x0, x1 - x0, lx),
            (bottom, top - bottom, ly),
            y_pos_inf,
            y_neg_inf,
            legend_fraction(&series, area_px),
        );
        Self {
            series,
            x: from_axis(x0, lx)..from_axis(x1, lx),
            y: y_range,
            x_span: x1 - x0,
            y_span: top - bottom,
            y_pos_inf: from_axis(y_pos_inf, ly),
            y_neg_inf: from_axis(y_neg_inf, ly),
            empty,
            legend,
        }
    }
}

/// The legend's estimated size as fractions `(width, height)` of the plotting area of a panel
/// whose whole area is `area_px`, plus a margin of one legend spacing.
fn legend_fraction(series: &[PreparedSeries], (w, h): (u32, u32)) -> (f64, f64) {
    let chars = series
        .iter()
        .map(|s| s.label.chars().count())
        .max()
        .unwrap_or(0);
    let legend_w =
        (LEGEND_MARGIN * 3 + LEGEND_KEY) as f64 + 0.6 * LEGEND_FONT as f64 * chars as f64;
    let legend_h = (LEGEND_MARGIN * 3) as f64 + series.len() as f64 * 1.5 * LEGEND_FONT as f64;
    let plot_w = w
        .saturating_sub(Y_LABEL_AREA + PANEL_MARGIN + PANEL_MARGIN_RIGHT)
        .max(1);
    let plot_h = h
        .saturating_sub(PANEL_CAPTION + X_LABEL_AREA + 2 * PANEL_MARGIN)
        .max(1);
    (legend_w / plot_w as f64, legend_h / plot_h as f64)
}

/// The legend corner that covers the fewest drawn points (lines and error bars sampled along
/// their length). Each axis is `(start, span, log)` in axis space; `legend_size` is the
/// legend's estimated width and height as fractions of the plotting area.
fn legend_position(
    series: &[PreparedSeries],
    (x0, xs, lx): (f64, f64, bool),
    (y0, ys, ly): (f64, f64, bool),
    y_pos_inf: f64,
    y_neg_inf: f64,
    legend_size: (f64, f64),
) -> SeriesLabelPosition {
    // Counts per corner: upper right, upper left, lower right, lower left.
    let mut counts = [0usize; 4];
    let (wf, hf) = legend_size;
    let mut add = |fx: f64, fy: f64| {
        let (left, right) = (fx < wf, fx > 1.0 - wf);
        let (lower, upper) = (fy < hf, fy > 1.0 - hf);
        counts[0] += usize::from(upper && right);
        counts[1] += usize::from(upper && left);
        counts[2] += usize::from(lower && right);
        counts[3] += usize::from(lower && left);
    };
    let fx = |x: f64| (to_axis(x, lx) - x0) / xs;
    for s in series {
        for seg in &s.segments {
            let pts: Vec<(f64, f64)> = seg
                .iter()
                .map(|&(x, y)| (fx(x), (to_axis(y, ly) - y0) / ys))
                .collect();
            for w in pts.windows(2) {
                for k in 0..8 {
                    let a = k as f64 / 8.0;
                    add(
                        w[0].0 + a * (w[1].0 - w[0].0),
                        w[0].1 + a * (w[1].1 - w[0].1),
                    );
                }
            }
            if let Some(&(x, y)) = pts.last() {
                add(x, y);
            }
        }
        for &(x, lo, hi) in &s.bars {
            let (lo, hi) = (to_axis(lo, ly), to_axis(hi, ly));
            for k in 0..=4 {
                add(fx(x), (lo + (hi - lo) * k as f64 / 4.0 - y0) / ys);
            }
        }
        for &x in &s.pos_inf {
            add(fx(x), (y_pos_inf - y0) / ys);
        }
        for &x in &s.neg_inf {
            add(fx(x), (y_neg_inf - y0) / ys);
        }
    }
    let best = (0..4).min_by_key(|&i| counts[i]).unwrap_or(0);
    [
        SeriesLabelPosition::UpperRight,
        SeriesLabelPosition::UpperLeft,
        SeriesLabelPosition::LowerRight,
        SeriesLabelPosition::LowerLeft,
    ][best]
        .clone()
}

/// Draws one panel, choosing linear or log coordinates.
fn draw_panel<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, panel: &Panel) -> DrawResult<DB> {
    let p = PreparedPanel::new(panel, area.dim_in_pixel());
    let (x, y) = (p.x.clone(), p.y.clone());
    let log = |r: Range<f64>| {
        let (bold, light) = log_ticks(r.start, r.end);
        r.log_scale().with_key_points(bold).with_light_points(light)
    };
    match (panel.log_x, panel.log_y) {
        (false, false) => draw_panel_in(area, panel, &p, x, y),
        (true, false) => draw_panel_in(area, panel, &p, log(x), y),
        (false, true) => draw_panel_in(area, panel, &p, x, log(y)),
        (true, true) => draw_panel_in(area, panel, &p, log(x), log(y)),
    }
}

/// Tick values for a log axis over `lo..hi` (`0 < lo < hi`): labelled (bold) and grid-only
/// (light) points.
///
/// Powers of ten when the range holds at least three (thinned to at most eight); otherwise
/// 1, 2, 5 × 10^k, or every 1…9 × 10^k if that gives fewer than three; as a last resort (a
/// range inside one narrow stretch of a decade) five points evenly spaced on the log scale,
/// rounded to two significant digits.
fn log_ticks(lo: f64, hi: f64) -> (Vec<f64>, Vec<f64>) {
    let (k0, k1) = (lo.log10().floor() as i32, hi.log10().ceil() as i32);
    let within = |v: &f64| *v >= lo * (1.0 - 1e-9) && *v <= hi * (1.0 + 1e-9);
    let with_mantissas = |ms: &[f64]| -> Vec<f64> {
        (k0..=k1)
            .flat_map(|k| ms.iter().map(move |m| m * 10f64.powi(k)))
            .filter(within)
            .collect()
    };
    let powers = with_mantissas(&[1.0]);
    let all = with_mantissas(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0]);
    if powers.len() >= 3 {
        let step = powers.len().div_ceil(8);
        let bold: Vec<f64> = powers.iter().copied().step_by(step).collect();
        let light = if step == 1 && powers.len() <= 6 {
            all
        } else {
            powers
        };
        return (bold, light);
    }
    let bold = with_mantissas(&[1.0, 2.0, 5.0]);
    if bold.len() >= 3 {
        return (bold, all);
    }
    if all.len() >= 3 {
        return (all.clone(), all);
    }
    let (t0, t1) = (lo.log10(), hi.log10());
    let even: Vec<f64> = (0..5)
        .map(|i| 10f64.powf(t0 + (t1 - t0) * (i as f64 + 0.5) / 5.0))
        .collect();
    // The fewest significant digits (two or more) that keep the five points distinct.
    let bold = (2..=15)
        .map(|digits| {
            even.iter()
                .map(|&v| {
                    let scale = 10f64.powi(v.log10().floor() as i32 + 1 - digits);
                    (v / scale).round() * scale
                })
                .collect::<Vec<f64>>()
        })
        .find(|b| b.windows(2).all(|w| w[0] < w[1]))
        .unwrap_or(even);
    (bold.clone(), bold)
}

/// Draws one panel in the given coordinates.
fn draw_panel_in<DB, XS, YS>(
    area: &DrawingArea<DB, Shift>,
    panel: &Panel,
    p: &PreparedPanel,
    xs: XS,
    ys: YS,
) -> DrawResult<DB>
where
    DB: DrawingBackend,
    XS: AsRangedCoord<Value = f64>,
    YS: AsRangedCoord<Value = f64>,
    XS::CoordDescType: ValueFormatter<f64>,
    YS::CoordDescType: ValueFormatter<f64>,
{
    let mut chart = ChartBuilder::on(area)
        .caption(&panel.title, (FONT, PANEL_TITLE_FONT))
        .margin(PANEL_MARGIN)
        .margin_right(PANEL_MARGIN_RIGHT)
        .x_label_area_size(X_LABEL_AREA)
        .y_label_area_size(Y_LABEL_AREA)
        .build_cartesian_2d(xs, ys)?;

    let (x_span, y_span) = (p.x_span, p.y_span);
    let x_fmt = move |v: &f64| fmt_tick(*v, if panel.log_x { 0.0 } else { x_span });
    let y_fmt = move |v: &f64| fmt_tick(*v, if panel.log_y { 0.0 } else { y_span });
    chart
        .configure_mesh()
        .x_desc(panel.x_label.as_str())
        .y_desc(panel.y_label.as_str())
        .x_labels(7)
        .y_labels(7)
        .max_light_lines(1)
        .x_label_formatter(&x_fmt)
        .y_label_formatter(&y_fmt)
        .label_style((FONT, 13))
        .axis_desc_style((FONT, 15))
        .draw()?;

    for (i, s) in p.series.iter().enumerate() {
        let colour = PALETTE[i % PALETTE.len()];
        let line = ShapeStyle::from(&colour).stroke_width(2);
        let bar = ShapeStyle::from(&colour.mix(0.7)).stroke_width(1);

        chart.draw_series(
            s.bars
                .iter()
                .map(|&(x, lo, hi)| PathElement::new(vec![(x, lo), (x, hi)], bar)),
        )?;
        chart.draw_series(s.bars.iter().flat_map(|&(x, lo, hi)| {
            [lo, hi]
                .map(|y| EmptyElement::at((x, y)) + PathElement::new(vec![(-3, 0), (3, 0)], bar))
        }))?;

        // Markers on every point of short series, and on isolated points of any series.
        let n: usize = s.segments.iter().map(Vec::len).sum();
        chart.draw_series(
            s.segments
                .iter()
                .filter(|seg| n <= 60 || seg.len() == 1)
                .flatten()
                .map(|&pt| Circle::new(pt, 3, colour.filled())),
        )?;
        chart.draw_series(
            s.pos_inf
                .iter()
                .map(|&x| TriangleMarker::new((x, p.y_pos_inf), 6, colour.filled())),
        )?;
        chart.draw_series(s.neg_inf.iter().map(|&x| {
            EmptyElement::at((x, p.y_neg_inf))
                + Polygon::new(vec![(-5, -4), (5, -4), (0, 5)], colour.filled())
        }))?;

        // The lines, carrying the legend entry (present even when nothing is drawable).
        chart
            .draw_series(
                s.segments
                    .iter()
                    .filter(|seg| seg.len() >= 2)
                    .map(|seg| PathElement::new(seg.clone(), line)),
            )?
            .label(s.label.as_str())
            .legend(move |(x, y)| {
                EmptyElement::at((x, y))
                    + PathElement::new(vec![(0, 0), (20, 0)], line)
                    + Circle::new((10, 0), 3, colour.filled())
            });
    }

    chart
        .configure_series_labels()
        .position(p.legend.clone())
        .margin(LEGEND_MARGIN)
        .legend_area_size(LEGEND_KEY)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.4))
        .label_font((FONT, LEGEND_FONT))
        .draw()?;

    if p.empty {
        let (px, py) = chart.plotting_area().get_pixel_range();
        let centre = ((px.start + px.end) / 2, (py.start + py.end) / 2);
        let style = TextStyle::from((FONT, 16).into_font())
            .color(&RGBColor(120, 120, 120))
            .pos(Pos::new(HPos::Center, VPos::Center));
        area.draw(&Text::new(
            "no finite data",
            area_relative(area, centre),
            style,
        ))?;
    }
    Ok(())
}

/// Converts absolute backend pixel coordinates to coordinates relative to `area`.
fn area_relative<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    (x, y): (i32, i32),
) -> (i32, i32) {
    let (ax, ay) = area.get_base_pixel();
    (x - ax, y - ay)
}

// ---------------------------------------------------------------------------------------------
// Heat maps.

/// Checks that `maps` is non-empty, fits the grid and every map is a non-empty rectangle.
fn validate_heatmaps(title: &str, rows: usize, cols: usize, maps: &[HeatMap]) -> Result<()> {
    let name = if title.is_empty() {
        "heat maps".to_string()
    } else {
        format!("heat maps {title:?}")
    };
    check_grid(&name, rows, cols, maps.len(), "maps")?;
    for (m, map) in maps.iter().enumerate() {
        let mname = format!("{name}: map {m} ({:?})", map.title);
        let width = map.values.first().map_or(0, Vec::len);
        if width == 0 {
            return Err(Error::Run(format!("{mname}: has no cells")));
        }
        if let Some((y, row)) = map
            .values
            .iter()
            .enumerate()
            .find(|(_, r)| r.len() != width)
        {
            return Err(Error::Run(format!(
                "{mname}: row y = {y} has {} cells but row y = 0 has {width}",
                row.len()
            )));
        }
    }
    Ok(())
}

/// The shared colour scale: min..max over the finite cells of all maps (magnitudes clamped to
/// [`MAX_MAGNITUDE`]), never degenerate.
fn colour_range(maps: &[HeatMap]) -> (f64, f64) {
    let mut e = Extent::default();
    maps.iter()
        .flat_map(|m| m.values.iter().flatten())
        .filter(|v| v.is_finite())
        .for_each(|&v| e.add(v.clamp(-MAX_MAGNITUDE, MAX_MAGNITUDE)));
    e.bounds()
}

/// The colour of `v` on the shared scale.
fn cell_colour(v: f64, (lo, hi): (f64, f64)) -> RGBColor {
    if v.is_finite() {
        ViridisRGB::get_color_normalized(v.clamp(lo, hi), lo, hi)
    } else {
        MISSING_CELL
    }
}

/// Draws a whole heat-map figure.
fn draw_heatmaps<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    note: Option<&str>,
    rows: usize,
    cols: usize,
    maps: &[HeatMap],
) -> DrawResult<DB> {
    let body = draw_header(root, title, note)?;
    let (grid, bar) = body.split_horizontally((WIDTH - COLOUR_BAR_WIDTH) as i32);
    let range = colour_range(maps);
    for (area, map) in grid.split_evenly((rows, cols)).iter().zip(maps) {
        draw_heatmap(area, map, range)?;
    }
    let missing = maps
        .iter()
        .flat_map(|m| m.values.iter().flatten())
        .any(|v| !v.is_finite());
    draw_colour_bar(&bar, range, missing)
}

/// Pixel sizes of a heat-map panel's furniture, used to make the cells square.
const HM_CAPTION: u32 = 30;
const HM_MARGIN: u32 = 8;
const HM_X_LABELS: u32 = 44;
const HM_Y_LABELS: u32 = 52;

/// Labels at whole cell coordinates only.
fn cell_label(v: &f64) -> String {
    if (v - v.round()).abs() < 1e-6 {
        format!("{}", v.round() as i64)
    } else {
        String::new()
    }
}

/// Draws one heat map with square cells, centred in `area`.
fn draw_heatmap<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    map: &HeatMap,
    range: (f64, f64),
) -> DrawResult<DB> {
    let (ny, nx) = (map.values.len(), map.values[0].len());
    let (w, h) = area.dim_in_pixel();
    let avail_w = w.saturating_sub(HM_Y_LABELS + 2 * HM_MARGIN).max(1);
    let avail_h = h
        .saturating_sub(HM_CAPTION + HM_X_LABELS + 2 * HM_MARGIN)
        .max(1);
    let cell = (avail_w as f64 / nx as f64).min(avail_h as f64 / ny as f64);
    let extra_w = (avail_w as f64 - cell * nx as f64).max(0.0) as u32;
    let extra_h = (avail_h as f64 - cell * ny as f64).max(0.0) as u32;

    let mut chart = ChartBuilder::on(area)
        .caption(&map.title, (FONT, 18))
        .margin_left(HM_MARGIN + extra_w / 2)
        .margin_right(HM_MARGIN + extra_w - extra_w / 2)
        .margin_top(HM_MARGIN + extra_h / 2)
        .margin_bottom(HM_MARGIN + extra_h - extra_h / 2)
        .x_label_area_size(HM_X_LABELS)
        .y_label_area_size(HM_Y_LABELS)
        .build_cartesian_2d(-0.5..nx as f64 - 0.5, -0.5..ny as f64 - 0.5)?;

    chart.draw_series(map.values.iter().enumerate().flat_map(|(y, row)| {
        row.iter().enumerate().map(move |(x, &v)| {
            let (x, y) = (x as f64, y as f64);
            Rectangle::new(
                [(x - 0.5, y - 0.5), (x + 0.5, y + 0.5)],
                cell_colour(v, range).filled(),
            )
        })
    }))?;

    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc("X")
        .y_desc("Y")
        .x_labels(nx.min(10))
        .y_labels(ny.min(10))
        .x_label_formatter(&cell_label)
        .y_label_formatter(&cell_label)
        .label_style((FONT, 13))
        .axis_desc_style((FONT, 15))
        .draw()?;
    Ok(())
}

/// Draws the vertical colour bar for `range`, with a grey "non-finite" swatch if `missing`.
fn draw_colour_bar<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    (lo, hi): (f64, f64),
    missing: bool,
) -> DrawResult<DB> {
    let (_, h) = area.dim_in_pixel();
    let mut chart = ChartBuilder::on(area)
        .margin_top(40)
        .margin_bottom(if missing { 90 } else { 50 })
        .margin_left(8)
        .margin_right(4)
        .set_label_area_size(LabelAreaPosition::Right, 66)
        .build_cartesian_2d(0.0..1.0, lo..hi)?;
    const STEPS: usize = 256;
    chart.draw_series((0..STEPS).map(|k| {
        let a = lo + (hi - lo) * k as f64 / STEPS as f64;
        let b = lo + (hi - lo) * (k + 1) as f64 / STEPS as f64;
        Rectangle::new(
            [(0.0, a), (1.0, b)],
            cell_colour(0.5 * (a + b), (lo, hi)).filled(),
        )
    }))?;
    let span = hi - lo;
    chart
        .configure_mesh()
        .disable_mesh()
        .disable_x_axis()
        .y_labels(8)
        .y_label_formatter(&|v| fmt_tick(*v, span))
        .label_style((FONT, 13))
        .draw()?;
    chart.plotting_area().draw(&Rectangle::new(
        [(0.0, lo), (1.0, hi)],
        BLACK.stroke_width(1),
    ))?;

    if missing {
        let (px, _) = chart.plotting_area().get_pixel_range();
        let (bx, _) = area.get_base_pixel();
        let x0 = px.start - bx;
        let x1 = px.end - bx;
        let y0 = h as i32 - 70;
        area.draw(&Rectangle::new(
            [(x0, y0), (x1, y0 + 18)],
            MISSING_CELL.filled(),
        ))?;
        area.draw(&Rectangle::new(
            [(x0, y0), (x1, y0 + 18)],
            BLACK.stroke_width(1),
        ))?;
        let style = TextStyle::from((FONT, 13).into_font()).pos(Pos::new(HPos::Left, VPos::Top));
        area.draw(&Text::new("non-finite", (x0, y0 + 24), style))?;
    }
    Ok(())
}

/// `n` with thousands separators: `5,000,000`.
pub fn thousands(n: u64) -> String {
    let digits = n.to_string();
    let mut out = String::new();
    for (i, c) in digits.chars().enumerate() {
        if i > 0 && (digits.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(c);
    }
    out
}

/// The note a figure made below the thesis' scale carries (`scale` 1 gives none).
pub fn scale_note(scale: f64, what: &str) -> Option<String> {
    (scale != 1.0).then(|| format!("REDUCED SCALE {scale}: {what}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Where test figures go: `$CASCADE_PLOT_TEST_DIR` if set (to look at them), else a
    /// temporary directory.
    fn out_dir() -> (Option<tempfile::TempDir>, PathBuf) {
        match std::env::var_os("CASCADE_PLOT_TEST_DIR") {
            Some(d) => (None, PathBuf::from(d)),
            None => {
                let t = tempfile::tempdir().unwrap();
                let p = t.path().to_path_buf();
                (Some(t), p)
            }
        }
    }

    fn series(label: &str, f: impl Fn(f64) -> f64, n: usize, err: bool) -> Series {
        let x: Vec<f64> = (1..=n).map(|i| i as f64 * 10.0).collect();
        let y: Vec<f64> = x.iter().map(|&x| f(x)).collect();
        let err = err.then(|| y.iter().map(|y| 0.1 * y.abs() + 0.02).collect());
        Series {
            label: label.into(),
            x,
            y,
            err,
        }
    }

    fn sample_figure() -> Figure {
        let lin = Panel {
            title: "Reward per episode".into(),
            x_label: "episode".into(),
            y_label: "mean reward".into(),
            series: vec![
                series("cascade", |x| 1.0 - (-x / 80.0).exp(), 30, true),
                series(
                    "single timescale",
                    |x| 0.8 * (1.0 - (-x / 40.0).exp()),
                    30,
                    true,
                ),
                series("fast only", |x| 0.5 + 0.3 * (x / 30.0).sin(), 30, false),
            ],
            log_x: false,
            log_y: false,
        };
        let log = Panel {
            title: "Relearning time".into(),
            x_label: "time since switch".into(),
            y_label: "episodes to relearn".into(),
            series: vec![
                series("cascade", |x| 5.0 * x.sqrt(), 8, true),
                Series {
                    label: "single timescale".into(),
                    x: vec![10.0, 100.0, 1000.0, 10000.0],
                    y: vec![3.0, 40.0, f64::INFINITY, f64::INFINITY],
                    err: Some(vec![1.0, 10.0, 0.0, 0.0]),
                },
            ],
            log_x: true,
            log_y: true,
        };
        Figure {
            title: "Sample figure: continual Q-learning".into(),
            note: Some("reduced scale: 100 episodes/epoch (scale 0.01)".into()),
            rows: 1,
            cols: 2,
            panels: vec![lin, log],
        }
    }

    fn assert_written(stem: &Path, texts: &[&str]) {
        let png = std::fs::read(with_ext(stem, "png")).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n", "PNG signature");
        assert!(png.len() > 5_000, "PNG is only {} bytes", png.len());
        let svg = std::fs::read_to_string(with_ext(stem, "svg")).unwrap();
        assert!(svg.starts_with("<svg"), "SVG starts with {:?}", &svg[..20]);
        for t in texts {
            assert!(svg.contains(t), "SVG lacks {t:?}");
        }
    }

    #[test]
    fn line_figure_writes_png_and_svg() {
        let (_tmp, dir) = out_dir();
        let stem = dir.join("nested/dir/figure_scale_0.01");
        let fig = sample_figure();
        write_line_figure(&stem, &fig).unwrap();
        assert_written(
            &stem,
            &[
                "Sample figure: continual Q-learning",
                "reduced scale: 100 episodes/epoch (scale 0.01)",
                "Reward per episode",
                "cascade",
                "single timescale",
                "fast only",
                "episodes to relearn",
                "▲ = +∞",
            ],
        );
    }

    #[test]
    fn heatmaps_write_png_and_svg() {
        let (_tmp, dir) = out_dir();
        let stem = dir.join("heatmaps");
        let map = |title: &str, (w, h): (usize, usize), f: &dyn Fn(usize, usize) -> f64| HeatMap {
            title: title.into(),
            values: (0..h).map(|y| (0..w).map(|x| f(x, y)).collect()).collect(),
        };
        let maps = vec![
            map("Q max, task A", (10, 10), &|x, y| (x + 2 * y) as f64 / 30.0),
            map("Q max, task B", (10, 10), &|x, y| {
                ((x * y) as f64).sqrt() / 9.0
            }),
            map("visits (NaN = never)", (10, 10), &|x, y| {
                if x == y {
                    f64::NAN
                } else {
                    (x as f64 - 4.5).abs() / 4.5
                }
            }),
            map("wide grid", (20, 5), &|x, _| x as f64 / 19.0),
        ];
        write_heatmaps(&stem, "Sample heat maps", Some("scale 0.01"), 2, 2, &maps).unwrap();
        assert_written(
            &stem,
            &[
                "Sample heat maps",
                "scale 0.01",
                "Q max, task A",
                "wide grid",
            ],
        );
    }

    #[test]
    fn non_finite_values_do_not_panic() {
        let (_tmp, dir) = out_dir();
        let nasty = [
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            0.0,
            -1.0,
            1.0,
            2.0,
        ];
        let mut panels = vec![];
        for (log_x, log_y) in [(false, false), (true, false), (false, true), (true, true)] {
            panels.push(Panel {
                title: format!("log_x {log_x} log_y {log_y}"),
                x_label: "x".into(),
                y_label: "y".into(),
                series: vec![
                    Series {
                        label: "mixed".into(),
                        x: vec![0.0, 1.0, 2.0, f64::NAN, 4.0, 5.0, 6.0],
                        y: nasty.to_vec(),
                        err: Some(vec![f64::NAN, 1.0, -1.0, f64::INFINITY, 5.0, 0.5, f64::MAX]),
                    },
                    Series {
                        label: "all NaN".into(),
                        x: vec![1.0, 2.0],
                        y: vec![f64::NAN, f64::NAN],
                        err: None,
                    },
                    Series {
                        label: "never relearnt".into(),
                        x: vec![1.0, 2.0, 3.0],
                        y: vec![f64::INFINITY; 3],
                        err: None,
                    },
                ],
                log_x,
                log_y,
            });
        }
        panels.push(Panel {
            title: "nothing drawable".into(),
            x_label: "x".into(),
            y_label: "y".into(),
            series: vec![Series {
                label: "NaN".into(),
                x: vec![f64::NAN],
                y: vec![f64::NAN],
                err: None,
            }],
            log_x: false,
            log_y: false,
        });
        panels.push(Panel {
            title: "one point".into(),
            x_label: "x".into(),
            y_label: "y".into(),
            series: vec![series("single", |_| 3.0, 1, true)],
            log_x: false,
            log_y: false,
        });
        let fig = Figure {
            title: "non-finite".into(),
            note: None,
            rows: 2,
            cols: 3,
            panels,
        };
        let stem = dir.join("non_finite");
        write_line_figure(&stem, &fig).unwrap();
        assert_written(
            &stem,
            &["never relearnt (▲ = +∞)", "mixed (▲ = +∞, ▼ = −∞)"],
        );

        let maps = [
            HeatMap {
                title: "all NaN".into(),
                values: vec![vec![f64::NAN; 3]; 2],
            },
            HeatMap {
                title: "constant".into(),
                values: vec![vec![1.0]],
            },
        ];
        write_heatmaps(&dir.join("non_finite_maps"), "t", None, 1, 2, &maps).unwrap();
        let maps = [HeatMap {
            title: "inf".into(),
            values: vec![
                vec![f64::INFINITY, f64::NEG_INFINITY, 0.5],
                vec![f64::MAX, f64::MIN, f64::MIN_POSITIVE],
            ],
        }];
        write_heatmaps(&dir.join("inf_maps"), "t", None, 1, 1, &maps).unwrap();
    }

    #[test]
    fn empty_input_is_an_error() {
        let (_tmp, dir) = out_dir();
        let stem = dir.join("empty");
        let mut fig = sample_figure();
        fig.panels.clear();
        let e = write_line_figure(&stem, &fig).unwrap_err();
        assert!(
            matches!(&e, Error::Run(m) if m.contains("no panels")),
            "{e}"
        );

        let mut fig = sample_figure();
        fig.panels[1].series.clear();
        let e = write_line_figure(&stem, &fig).unwrap_err();
        assert!(
            matches!(&e, Error::Run(m) if m.contains("panel 1") && m.contains("no series")),
            "{e}"
        );

        let mut fig = sample_figure();
        fig.panels[0].series[2].x.clear();
        fig.panels[0].series[2].y.clear();
        let e = write_line_figure(&stem, &fig).unwrap_err();
        assert!(
            matches!(&e, Error::Run(m) if m.contains("fast only") && m.contains("no points")),
            "{e}"
        );

        let mut fig = sample_figure();
        fig.panels[0].series[0].y.pop();
        let e = write_line_figure(&stem, &fig).unwrap_err();
        assert!(matches!(&e, Error::Run(m) if m.contains("y has 29")), "{e}");

        let mut fig = sample_figure();
        fig.cols = 1;
        let e = write_line_figure(&stem, &fig).unwrap_err();
        assert!(
            matches!(&e, Error::Run(m) if m.contains("do not fit")),
            "{e}"
        );

        let e = write_heatmaps(&stem, "t", None, 1, 1, &[]).unwrap_err();
        assert!(matches!(&e, Error::Run(m) if m.contains("no maps")), "{e}");
        let empty = HeatMap {
            title: "e".into(),
            values: vec![],
        };
        let e = write_heatmaps(&stem, "t", None, 1, 1, &[empty]).unwrap_err();
        assert!(matches!(&e, Error::Run(m) if m.contains("no cells")), "{e}");
        let ragged = HeatMap {
            title: "r".into(),
            values: vec![vec![1.0, 2.0], vec![1.0]],
        };
        let e = write_heatmaps(&stem, "t", None, 1, 1, &[ragged]).unwrap_err();
        assert!(
            matches!(&e, Error::Run(m) if m.contains("row y = 1")),
            "{e}"
        );
        assert!(!with_ext(&stem, "png").exists());
    }

    #[test]
    fn unwritable_path_is_an_io_error() {
        let tmp = tempfile::tempdir().unwrap();
        let file = tmp.path().join("a_file");
        std::fs::write(&file, "not a directory").unwrap();
        let e = write_line_figure(&file.join("fig"), &sample_figure()).unwrap_err();
        assert!(matches!(e, Error::Io { .. }), "{e}");
        // A directory where the PNG should go.
        let stem = tmp.path().join("fig");
        std::fs::create_dir(with_ext(&stem, "png")).unwrap();
        let e = write_line_figure(&stem, &sample_figure()).unwrap_err();
        assert!(matches!(e, Error::Io { .. }), "{e}");
    }

    #[test]
    fn tick_labels_are_short() {
        assert_eq!(fmt_tick(0.30000000000000004, 1.0), "0.3");
        assert_eq!(fmt_tick(1000.0, 1000.0), "1000");
        assert_eq!(fmt_tick(2.5e-17, 1.0), "0");
        assert_eq!(fmt_tick(250000.0, 1e6), "2.5e5");
        assert_eq!(fmt_tick(1e-5, 0.0), "1e-5");
        assert_eq!(fmt_tick(-0.125, 1.0), "-0.125");
    }

    #[test]
    fn log_ticks_cover_any_range() {
        assert_eq!(
            log_ticks(0.5, 20_000.0).0,
            vec![1.0, 10.0, 100.0, 1000.0, 10_000.0]
        );
        assert_eq!(log_ticks(2.0, 60.0).0, vec![2.0, 5.0, 10.0, 20.0, 50.0]);
        assert_eq!(log_ticks(1e-30, 1e30).0.len(), 8);
        for (lo, hi) in [(20.0, 80.0), (21.0, 22.0), (0.0123, 0.0124), (3.0, 3.0001)] {
            let (bold, light) = log_ticks(lo, hi);
            assert!(bold.len() >= 3, "{lo}..{hi}: {bold:?}");
            assert!(!light.is_empty());
            assert!(bold.iter().all(|v| v.is_finite() && *v > 0.0));
            assert!(bold.windows(2).all(|w| w[0] < w[1]), "{lo}..{hi}: {bold:?}");
        }
    }
}
