//! PNG charts for reproducing the paper's figures.
//!
//! * figure 2a: training curves, mean across seeds with a min/max (or std) band;
//! * figures 2b and 5: return against a swept parameter with a 95 % CI band;
//! * figure 7: per-step reward after an impact;
//! * figure 8: an episode trace in stacked panels ([`stacked_charts`]) and a θ–θ̇ phase
//!   portrait (a [`Series`] whose `x` is θ and `y` is θ̇; x need not be sorted).
//!
//! # Why these choices
//!
//! `plotters` is built with `default-features = false` and only the bitmap backend, the PNG
//! encoder, the line/area/point series and the `ab_glyph` text renderer. Its default `ttf`
//! feature goes through `font-kit`, which links the system fontconfig/freetype and pulls in a
//! much bigger dependency tree; `ab_glyph` is pure Rust (a TTF parser and rasteriser) and
//! compiles in seconds. The price is that `ab_glyph` knows no system fonts: a font must be
//! registered by hand. We load `DejaVuSans.ttf` once per process (a [`OnceLock`]) from the
//! file named by the environment variable `ARA3C_FONT` if it is set, or else from a short
//! list of standard paths (Debian's `fonts-dejavu-core` puts it in
//! `/usr/share/fonts/truetype/dejavu/`). Without a font every plotting call fails with an
//! error that says to install `fonts-dejavu-core` or set `ARA3C_FONT`; nothing panics.
//!
//! Non-finite points (NaN, ±inf) are skipped: a line is broken at them and a band is drawn
//! only over runs where the point and both band edges are finite. Empty charts and series,
//! and x/y/band length mismatches, are errors naming the chart and the series.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use anyhow::{anyhow, bail, Result};
use plotters::prelude::*;
use plotters::style::{register_font, FontStyle};

/// Width and height of a [`line_chart`] PNG, in pixels.
pub const CHART_SIZE: (u32, u32) = (900, 600);
/// Height of one panel of a [`stacked_charts`] PNG (the width is `CHART_SIZE.0`).
pub const PANEL_HEIGHT: u32 = 300;

/// Environment variable naming a TTF font file to use instead of the standard paths.
pub const FONT_ENV: &str = "ARA3C_FONT";

/// Where DejaVu Sans lives on common systems (Debian/Ubuntu first).
const FONT_PATHS: &[&str] = &[
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu-sans-fonts/DejaVuSans.ttf",
    "/usr/local/share/fonts/DejaVuSans.ttf",
    "/Library/Fonts/DejaVuSans.ttf",
];

/// The font family every text element uses; the loaded font is registered under this name.
const FAMILY: &str = "sans-serif";

/// Distinct colours, cycled over the series of a chart: matplotlib's "tab10", then six dark
/// ones, so that a card of 11 methods and the oracle repeats no colour.
const PALETTE: &[RGBColor] = &[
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
    RGBColor(0, 0, 0),
    RGBColor(128, 0, 0),
    RGBColor(0, 0, 128),
    RGBColor(128, 128, 0),
    RGBColor(0, 128, 128),
    RGBColor(255, 215, 0),
];

/// One curve of a chart.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Shown in the legend (drawn when a chart has more than one series).
    pub label: String,
    pub x: Vec<f64>,
    pub y: Vec<f64>,
    /// optional (low, high) band drawn as a translucent area in the series colour
    pub band: Option<(Vec<f64>, Vec<f64>)>,
}

/// One set of axes with its series.
#[derive(Debug, Clone, PartialEq)]
pub struct Chart {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
}

/// One chart, PNG, 900x600 default.
/// Plots are PNG files: another extension would reach the image encoder as an unreadable error.
fn check_png(path: &Path) -> Result<()> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    if ext.as_deref() != Some("png") {
        bail!(
            "cannot draw plot {}: plot files are PNG images, so the name must end in .png",
            path.display()
        );
    }
    Ok(())
}

pub fn line_chart(path: &std::path::Path, chart: &Chart) -> anyhow::Result<()> {
    check_png(path)?;
    let ranges = validate(chart)?;
    ensure_font()?;
    let root = BitMapBackend::new(path, CHART_SIZE).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_err(path, e))?;
    draw_chart(&root, chart, ranges).map_err(|e| plot_err(path, e))?;
    root.present().map_err(|e| plot_err(path, e))
}

/// Several charts stacked vertically in one PNG (shared figure), e.g. figure 8's three panels.
///
/// The image is `CHART_SIZE.0` wide and `PANEL_HEIGHT` per panel high (at least
/// `CHART_SIZE.1`).
pub fn stacked_charts(path: &std::path::Path, charts: &[Chart]) -> anyhow::Result<()> {
    check_png(path)?;
    if charts.is_empty() {
        bail!("stacked chart {}: no charts given", path.display());
    }
    let ranges = charts.iter().map(validate).collect::<Result<Vec<_>>>()?;
    ensure_font()?;
    let (w, h) = stacked_size(charts.len());
    let root = BitMapBackend::new(path, (w, h)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_err(path, e))?;
    let panels = root.split_evenly((charts.len(), 1));
    for ((panel, chart), r) in panels.iter().zip(charts).zip(ranges) {
        draw_chart(panel, chart, r).map_err(|e| plot_err(path, e))?;
    }
    root.present().map_err(|e| plot_err(path, e))
}

/// Width and height of one panel of a [`grid_charts`] PNG, in pixels.
pub const GRID_PANEL: (u32, u32) = (560, 340);

/// Several charts in a grid of `columns` columns (row by row), e.g. the robustness card's one
/// panel per test. Why a grid: a dozen stacked full-width panels make an image too tall to read.
pub fn grid_charts(path: &std::path::Path, charts: &[Chart], columns: usize) -> anyhow::Result<()> {
    if charts.is_empty() {
        bail!("grid chart {}: no charts given", path.display());
    }
    let ranges = charts.iter().map(validate).collect::<Result<Vec<_>>>()?;
    ensure_font()?;
    let columns = columns.clamp(1, charts.len());
    // Several series with the same labels in every panel: one legend in a cell of its own, since
    // a legend inside each panel covers some of its data (a dozen entries, a third of it).
    let labels = |c: &Chart| c.series.iter().map(|s| s.label.clone()).collect::<Vec<_>>();
    let shared = columns > 1
        && charts[0].series.len() > SHARED_LEGEND_FROM
        && charts.iter().all(|c| labels(c) == labels(&charts[0]));
    let cells = charts.len() + usize::from(shared);
    let rows = cells.div_ceil(columns);
    let (w, h) = (GRID_PANEL.0 * columns as u32, GRID_PANEL.1 * rows as u32);
    let root = BitMapBackend::new(path, (w, h)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_err(path, e))?;
    let panels = root.split_evenly((rows, columns));
    for ((panel, chart), r) in panels.iter().zip(charts).zip(ranges) {
        draw_chart_with(panel, chart, r, !shared).map_err(|e| plot_err(path, e))?;
    }
    if shared {
        draw_legend(&panels[charts.len()], &labels(&charts[0])).map_err(|e| plot_err(path, e))?;
    }
    root.present().map_err(|e| plot_err(path, e))
}

/// From how many series a [`grid_charts`] figure draws one shared legend: any legend inside
/// the panels covers some panel's data (the card's joint panel, for one).
const SHARED_LEGEND_FROM: usize = 1;

/// A legend alone in `area`: one line of each series' colour and its label, in series order.
fn draw_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    labels: &[String],
) -> std::result::Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let (_, h) = area.dim_in_pixel();
    let step = ((h as i32 - 30) / labels.len().max(1) as i32).clamp(12, 24);
    let font = (FAMILY, (step - 4).min(18));
    for (k, label) in labels.iter().enumerate() {
        let y = 20 + step * k as i32;
        let line = PALETTE[k % PALETTE.len()].stroke_width(3);
        area.draw(&PathElement::new(vec![(40, y), (80, y)], line))?;
        area.draw(&Text::new(label.as_str(), (92, y - step / 2 + 2), font))?;
    }
    Ok(())
}

/// Pixel size of a [`stacked_charts`] image with `n` panels.
pub fn stacked_size(n: usize) -> (u32, u32) {
    let h = PANEL_HEIGHT.saturating_mul(u32::try_from(n).unwrap_or(u32::MAX));
    (CHART_SIZE.0, h.max(CHART_SIZE.1))
}

fn plot_err(path: &Path, e: impl std::fmt::Display) -> anyhow::Error {
    // plotters' messages can span lines; keep ours to one.
    let msg = e
        .to_string()
        .split_whitespace()
        .collect::<Vec<_>>()
        .join(" ");
    anyhow!("cannot draw plot {}: {msg}", path.display())
}

/// Loads and registers the font once per process; later calls return the cached outcome.
fn ensure_font() -> Result<()> {
    static FONT: OnceLock<std::result::Result<PathBuf, String>> = OnceLock::new();
    FONT.get_or_init(load_font)
        .as_ref()
        .map(|_| ())
        .map_err(|e| anyhow!("{e}"))
}

fn load_font() -> std::result::Result<PathBuf, String> {
    let candidates: Vec<PathBuf> = match std::env::var_os(FONT_ENV) {
        Some(p) if !p.is_empty() => vec![PathBuf::from(p)],
        _ => FONT_PATHS.iter().map(PathBuf::from).collect(),
    };
    let mut tried = Vec::new();
    for p in &candidates {
        match std::fs::read(p) {
            Ok(bytes) => {
                // register_font wants 'static bytes; one font, loaded once per process.
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                return register_font(FAMILY, FontStyle::Normal, bytes)
                    .map(|()| p.clone())
                    .map_err(|_| {
                        format!("font {} is not a valid TrueType/OpenType font", p.display())
                    });
            }
            Err(e) => tried.push(format!("{} ({e})", p.display())),
        }
    }
    Err(format!(
        "no font for plot text: install fonts-dejavu-core or set {FONT_ENV} to a .ttf file; tried {}",
        tried.join(", ")
    ))
}

type Range = (f64, f64);

/// Checks shapes and returns the (x, y) axis ranges, margins included.
fn validate(chart: &Chart) -> Result<(Range, Range)> {
    let name = |s: &Series| format!("series '{}' of chart '{}'", s.label, chart.title);
    if chart.series.is_empty() {
        bail!("nothing to plot in '{}': no data was given", chart.title);
    }
    let (mut xs, mut ys) = (Extent::default(), Extent::default());
    for s in &chart.series {
        if s.x.is_empty() {
            bail!("nothing to plot for {}: it has no points", name(s));
        }
        if s.x.len() != s.y.len() {
            bail!(
                "{}: x has {} points but y has {}",
                name(s),
                s.x.len(),
                s.y.len()
            );
        }
        if let Some((lo, hi)) = &s.band {
            if lo.len() != s.x.len() || hi.len() != s.x.len() {
                bail!(
                    "{}: x has {} points but the band has {} low and {} high",
                    name(s),
                    s.x.len(),
                    lo.len(),
                    hi.len()
                );
            }
        }
        for (i, (&x, &y)) in s.x.iter().zip(&s.y).enumerate() {
            if !x.is_finite() {
                continue;
            }
            let band = s.band.as_ref().map(|(lo, hi)| (lo[i], hi[i]));
            let band_ok = band.is_some_and(|(l, h)| l.is_finite() && h.is_finite());
            if y.is_finite() || band_ok {
                xs.add(x);
            }
            if y.is_finite() {
                ys.add(y);
            }
            if let (Some((l, h)), true) = (band, band_ok) {
                ys.add(l);
                ys.add(h);
            }
        }
    }
    match (xs.range(0.02), ys.range(0.05)) {
        (Some(x), Some(y)) => Ok((x, y)),
        _ => bail!("chart '{}' has no finite data points", chart.title),
    }
}

#[derive(Default)]
struct Extent(Option<(f64, f64)>);

impl Extent {
    fn add(&mut self, v: f64) {
        self.0 = Some(match self.0 {
            None => (v, v),
            Some((lo, hi)) => (lo.min(v), hi.max(v)),
        });
    }

    /// The extent widened by `margin` of its span on each side (a flat extent gets ±max(|v|/10, 1)/2).
    fn range(&self, margin: f64) -> Option<Range> {
        let (lo, hi) = self.0?;
        let span = hi - lo;
        if span > 0.0 && span.is_finite() {
            Some((lo - margin * span, hi + margin * span))
        } else {
            let pad = (lo.abs() * 0.1).max(1.0) / 2.0;
            Some((lo - pad, hi + pad))
        }
    }
}

/// Decimals enough to tell apart ticks over `span`: plotters puts at most 10 labels on an
/// axis, so the tick step is at least `span / 10`.
fn tick_decimals(span: f64) -> usize {
    let step = span / 10.0;
    if step > 0.0 && step.is_finite() {
        (-step.log10()).ceil().clamp(0.0, 9.0) as usize
    } else {
        1
    }
}

/// A tick label with `decimals` digits, never "-0.0".
fn tick_label(v: f64, decimals: usize) -> String {
    let s = format!("{v:.decimals$}");
    match s.strip_prefix('-') {
        Some(rest) if rest.chars().all(|c| c == '0' || c == '.') => rest.to_string(),
        _ => s,
    }
}

/// Maximal runs of consecutive indices where `ok(i)` holds.
fn runs(n: usize, ok: impl Fn(usize) -> bool) -> Vec<std::ops::Range<usize>> {
    let mut out = Vec::new();
    let mut start = None;
    for i in 0..=n {
        match (i < n && ok(i), start) {
            (true, None) => start = Some(i),
            (false, Some(s)) => {
                out.push(s..i);
                start = None;
            }
            _ => {}
        }
    }
    out
}

/// The largest title size from 22 px down to 11 px at which `title` fits the area's width, so a
/// long title is smaller rather than cut at both ends.
fn title_size<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    title: &str,
) -> u32 {
    let room = area.dim_in_pixel().0.saturating_sub(24);
    (11..=22)
        .rev()
        .find(|&size| {
            area.estimate_text_size(title, &(FAMILY, size).into_text_style(area))
                .is_ok_and(|(w, _)| w <= room)
        })
        .unwrap_or(11)
}

/// The corner of the plot where the legend covers the fewest data points (upper right when
/// tied), so that it hides no curve where a free corner exists.
fn legend_corner(chart: &Chart, ((x0, x1), (y0, y1)): (Range, Range)) -> SeriesLabelPosition {
    // The legend's box, as fractions of the plot: about 45 % wide and 12 % high per line.
    let (w, h) = (0.45, (0.08 * chart.series.len() as f64 + 0.05).min(0.6));
    let corners = [
        (
            SeriesLabelPosition::UpperRight,
            (1.0 - w, 1.0),
            (1.0 - h, 1.0),
        ),
        (SeriesLabelPosition::UpperLeft, (0.0, w), (1.0 - h, 1.0)),
        (SeriesLabelPosition::LowerRight, (1.0 - w, 1.0), (0.0, h)),
        (SeriesLabelPosition::LowerLeft, (0.0, w), (0.0, h)),
    ];
    let inside = |(fx, fy): (f64, f64), (ax, bx): (f64, f64), (ay, by): (f64, f64)| {
        fx >= ax && fx <= bx && fy >= ay && fy <= by
    };
    let mut best = (usize::MAX, SeriesLabelPosition::UpperRight);
    for (pos, xs, ys) in corners {
        let mut hits = 0;
        for s in &chart.series {
            // Each segment sampled at a few points, so a line crossing the box counts.
            for (wx, wy) in s.x.windows(2).zip(s.y.windows(2)) {
                let ((xa, xb), (ya, yb)) = ((wx[0], wx[1]), (wy[0], wy[1]));
                for t in [0.0, 0.25, 0.5, 0.75, 1.0] {
                    let (x, y) = (xa + t * (xb - xa), ya + t * (yb - ya));
                    let f = ((x - x0) / (x1 - x0), (y - y0) / (y1 - y0));
                    if f.0.is_finite() && f.1.is_finite() && inside(f, xs, ys) {
                        hits += 1;
                    }
                }
            }
            if s.x.len() == 1 {
                let f = ((s.x[0] - x0) / (x1 - x0), (s.y[0] - y0) / (y1 - y0));
                if inside(f, xs, ys) {
                    hits += 1;
                }
            }
        }
        if hits < best.0 {
            best = (hits, pos);
        }
    }
    best.1
}

fn draw_chart<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    chart: &Chart,
    ranges: (Range, Range),
) -> std::result::Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    draw_chart_with(area, chart, ranges, true)
}

/// [`draw_chart`], with its legend (`legend`, when it has more than one series) or without.
fn draw_chart_with<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    chart: &Chart,
    ((x0, x1), (y0, y1)): (Range, Range),
    legend: bool,
) -> std::result::Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let mut builder = ChartBuilder::on(area);
    builder
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(70);
    if !chart.title.is_empty() {
        builder.caption(&chart.title, (FAMILY, title_size(area, &chart.title)));
    }
    let mut ctx = builder.build_cartesian_2d(x0..x1, y0..y1)?;
    let (x_dec, y_dec) = (tick_decimals(x1 - x0), tick_decimals(y1 - y0));
    let x_fmt = move |v: &f64| tick_label(*v, x_dec);
    let y_fmt = move |v: &f64| tick_label(*v, y_dec);
    ctx.configure_mesh()
        .x_label_formatter(&x_fmt)
        .y_label_formatter(&y_fmt)
        .x_desc(chart.x_label.as_str())
        .y_desc(chart.y_label.as_str())
        .label_style((FAMILY, 14))
        .axis_desc_style((FAMILY, 16))
        .light_line_style(RGBColor(235, 235, 235))
        .bold_line_style(RGBColor(210, 210, 210))
        .draw()?;

    // Bands first, so every line is drawn on top of every band.
    for (k, s) in chart.series.iter().enumerate() {
        let Some((lo, hi)) = &s.band else { continue };
        let colour = PALETTE[k % PALETTE.len()];
        let ok = |i: usize| s.x[i].is_finite() && lo[i].is_finite() && hi[i].is_finite();
        for r in runs(s.x.len(), ok) {
            let mut pts: Vec<(f64, f64)> = r.clone().map(|i| (s.x[i], hi[i])).collect();
            pts.extend(r.rev().map(|i| (s.x[i], lo[i])));
            ctx.draw_series(std::iter::once(Polygon::new(pts, colour.mix(0.2).filled())))?;
        }
    }

    for (k, s) in chart.series.iter().enumerate() {
        let colour = PALETTE[k % PALETTE.len()];
        let line = colour.stroke_width(2);
        let ok = |i: usize| s.x[i].is_finite() && s.y[i].is_finite();
        for r in runs(s.x.len(), ok) {
            if r.len() == 1 {
                // An isolated point between gaps would vanish as a line: mark it.
                let i = r.start;
                ctx.draw_series(std::iter::once(Circle::new(
                    (s.x[i], s.y[i]),
                    3,
                    colour.filled(),
                )))?;
            } else {
                // Segment by segment: plotters joins a thick polyline with mitres, which shoot
                // far past the data (and the frame) where a noisy curve turns sharply.
                let pts: Vec<(f64, f64)> = r.map(|i| (s.x[i], s.y[i])).collect();
                ctx.draw_series(
                    pts.windows(2)
                        .map(|w| PathElement::new(vec![w[0], w[1]], line)),
                )?;
            }
        }
        // An empty series carrying only the legend entry.
        ctx.draw_series(std::iter::empty::<Circle<(f64, f64), i32>>())?
            .label(s.label.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], line));
    }

    if legend && chart.series.len() > 1 {
        ctx.configure_series_labels()
            .position(legend_corner(chart, ((x0, x1), (y0, y1))))
            .label_font((FAMILY, 14))
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(160, 160, 160))
            .draw()?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_grid_of_many_series_draws_one_legend_in_a_cell_of_its_own() {
        let chart = |n: usize| Chart {
            title: "t".into(),
            x_label: "x".into(),
            y_label: "y".into(),
            series: (0..n)
                .map(|k| Series {
                    label: format!("series {k}"),
                    x: vec![0.0, 1.0],
                    y: vec![k as f64, 1.0],
                    band: None,
                })
                .collect(),
        };
        let dir = tempfile::tempdir().unwrap();
        // The PNG's size, from its IHDR chunk.
        let size = |series: usize| {
            let path = dir.path().join(format!("grid{series}.png"));
            grid_charts(&path, &vec![chart(series); 6], 3).unwrap();
            let b = std::fs::read(&path).unwrap();
            let be = |i: usize| u32::from_be_bytes(b[i..i + 4].try_into().unwrap());
            (be(16), be(20))
        };
        // One series: no legend, two full rows. More: a third row holds the one legend.
        assert_eq!(size(1), (3 * GRID_PANEL.0, 2 * GRID_PANEL.1));
        assert_eq!(size(2), (3 * GRID_PANEL.0, 3 * GRID_PANEL.1));
        assert_eq!(size(14), (3 * GRID_PANEL.0, 3 * GRID_PANEL.1));
    }

    #[test]
    fn long_titles_shrink_to_fit_instead_of_being_cut() {
        ensure_font().unwrap();
        let mut buf = vec![0u8; (CHART_SIZE.0 * CHART_SIZE.1 * 3) as usize];
        let area = BitMapBackend::with_buffer(&mut buf, CHART_SIZE).into_drawing_area();
        assert_eq!(title_size(&area, "figure 5"), 22);
        let long = "figure 2b: return vs difficulty, adversary = the adversary trained by the AR-A3C run of the same seed";
        let size = title_size(&area, long);
        assert!(size < 22, "{size}");
        let (w, _) = area
            .estimate_text_size(long, &(FAMILY, size).into_text_style(&area))
            .unwrap();
        assert!(w <= CHART_SIZE.0 - 24, "{w}");
    }
}
