//! PNG figures: a run's tracking, control, estimates and sliding variable (the paper's
//! figs. 4–6), the overlay of several runs (`afsmc compare`), and a soak's lateness
//! histogram and per-minute maxima. Drawn with `plotters`; text uses one TrueType file
//! loaded with `ab_glyph`, so no system font lookup (fontconfig) is involved.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::prelude::*;

use crate::record::{Report, Row};

/// A TrueType file to use instead of the built-in candidates.
pub const FONT_ENV: &str = "AFSMC_FONT";

/// Where the usual distributions put DejaVu Sans (Debian: `fonts-dejavu-core`) or a
/// look-alike.
const FONT_CANDIDATES: &[&str] = &[
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu-sans-fonts/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
    "/usr/share/fonts/truetype/freefont/FreeSans.ttf",
];

/// The font family the figures use. plotters' ab_glyph layout ignores side bearings, so
/// a combining mark (f̂) lands beside its letter: the figures say f_hat and g_hat, the
/// telemetry's column names.
const FAMILY: &str = "sans-serif";

/// The paper's zoom window (figs. 4 and 5), in seconds.
pub const PAPER_ZOOM_S: (f64, f64) = (7.6, 7.8);

/// Tableau 10: distinguishable, and still distinguishable in grey.
pub const PALETTE: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
];

/// Why a figure could not be drawn.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// No TrueType font was found to write the labels with.
    #[error(
        "no TrueType font for the plots (looked at {looked}); install fonts-dejavu-core or set \
         AFSMC_FONT to a .ttf file"
    )]
    NoFont { looked: String },
    /// Drawing or encoding the PNG failed.
    #[error("cannot draw {path}: {detail}")]
    Draw { path: String, detail: String },
    /// There is nothing to draw (no rows, no bins).
    #[error("nothing to plot in {path}: {why}")]
    Empty { path: String, why: String },
}

/// A figure written into a run folder.
#[derive(Clone, Debug, PartialEq)]
pub struct Figure {
    /// The file name, relative to the run folder.
    pub file: String,
    /// What it shows, in one sentence.
    pub caption: String,
}

/// Registers the font once per process. The bytes are leaked on purpose: plotters keeps
/// a `&'static` reference for the life of the process.
fn ensure_font() -> Result<(), PlotError> {
    static LOADED: OnceLock<Result<(), String>> = OnceLock::new();
    LOADED
        .get_or_init(|| {
            let candidates: Vec<String> = std::env::var(FONT_ENV)
                .ok()
                .into_iter()
                .chain(FONT_CANDIDATES.iter().map(|s| s.to_string()))
                .collect();
            for path in &candidates {
                let Ok(bytes) = std::fs::read(path) else {
                    continue;
                };
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font(FAMILY, FontStyle::Normal, bytes).is_ok() {
                    let bold = path.replace(".ttf", "-Bold.ttf");
                    if let Ok(b) = std::fs::read(&bold) {
                        let b: &'static [u8] = Box::leak(b.into_boxed_slice());
                        let _ = plotters::style::register_font(FAMILY, FontStyle::Bold, b);
                    }
                    return Ok(());
                }
            }
            Err(candidates.join(", "))
        })
        .clone()
        .map_err(|looked| PlotError::NoFont { looked })
}

fn draw_error(path: &Path) -> impl Fn(&dyn std::fmt::Display) -> PlotError + '_ {
    move |e| PlotError::Draw {
        path: path.display().to_string(),
        detail: e.to_string(),
    }
}

/// One line of a panel; non-finite y values break the line.
#[derive(Clone, Debug)]
pub struct Series {
    pub label: String,
    pub color: RGBColor,
    pub width: u32,
    pub dashed: bool,
    pub points: Vec<(f64, f64)>,
}

impl Series {
    pub fn new(label: impl Into<String>, color: RGBColor, points: Vec<(f64, f64)>) -> Self {
        Self {
            label: label.into(),
            color,
            width: 2,
            dashed: false,
            points,
        }
    }

    pub fn dashed(mut self) -> Self {
        self.dashed = true;
        self
    }

    pub fn width(mut self, width: u32) -> Self {
        self.width = width;
        self
    }

    /// The finite runs of points inside `x_range`.
    fn segments(&self, x_range: (f64, f64)) -> Vec<Vec<(f64, f64)>> {
        let mut out = Vec::new();
        let mut current = Vec::new();
        for &(x, y) in &self.points {
            if x < x_range.0 || x > x_range.1 {
                continue;
            }
            if x.is_finite() && y.is_finite() {
                current.push((x, y));
            } else if !current.is_empty() {
                out.push(std::mem::take(&mut current));
            }
        }
        if !current.is_empty() {
            out.push(current);
        }
        out
    }
}

/// One chart of a figure: a time axis (or any x) and the series on it.
#[derive(Clone, Debug)]
pub struct Panel {
    pub caption: String,
    pub x_label: String,
    pub y_label: String,
    pub x_range: (f64, f64),
    pub series: Vec<Series>,
    /// Said in the panel when none of its series has a finite point.
    pub empty_note: String,
    /// The y axis reaches 0 whatever the data.
    pub include_zero: bool,
}

/// A tick label that stays short whatever the scale (1e-5 rad zooms, 50 N controls).
fn tick_label(v: f64, span: f64) -> String {
    // A tick at zero computed as ±1e-19 reads "0", not "-0.0000".
    if v == 0.0 || v.abs() < span * 1e-9 {
        return "0".into();
    }
    if span < 1e-3 || v.abs() >= 1e5 {
        return format!("{v:.2e}");
    }
    // One decimal more than the span needs, then trailing zeros dropped: 0.25 stays
    // "0.25" and 0.20 reads "0.2".
    let decimals = (-(span.log10()).floor() + 2.0).clamp(0.0, 7.0) as usize;
    let s = format!("{v:.decimals$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

/// The y range covering every finite point in the x range, padded by 5 %.
fn y_range(series: &[Series], x_range: (f64, f64)) -> Option<(f64, f64)> {
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    for s in series {
        for seg in s.segments(x_range) {
            for (_, y) in seg {
                lo = lo.min(y);
                hi = hi.max(y);
            }
        }
    }
    if !lo.is_finite() || !hi.is_finite() {
        return None;
    }
    let span = hi - lo;
    let pad = if span > 0.0 {
        0.05 * span
    } else {
        (hi.abs() * 0.05).max(1e-9)
    };
    Some((lo - pad, hi + pad))
}

/// The corner where the legend hides the fewest points (upper right on a tie).
fn legend_corner(series: &[Series], x: (f64, f64), y: (f64, f64)) -> SeriesLabelPosition {
    let corners = [
        (SeriesLabelPosition::UpperRight, true, true),
        (SeriesLabelPosition::UpperLeft, false, true),
        (SeriesLabelPosition::LowerRight, true, false),
        (SeriesLabelPosition::LowerLeft, false, false),
    ];
    let (xs, ys) = (x.1 - x.0, y.1 - y.0);
    let hidden = |right: bool, upper: bool| {
        series
            .iter()
            .flat_map(|s| s.points.iter())
            .filter(|(px, py)| {
                let fx = (px - x.0) / xs;
                let fy = (py - y.0) / ys;
                (if right { fx > 0.7 } else { fx < 0.3 })
                    && (if upper { fy > 0.75 } else { fy < 0.25 })
            })
            .count()
    };
    corners
        .iter()
        .min_by_key(|(_, right, upper)| hidden(*right, *upper))
        .map_or(SeriesLabelPosition::UpperRight, |c| c.0.clone())
}

fn draw_panel(
    area: &DrawingArea<BitMapBackend<'_>, Shift>,
    panel: &Panel,
    path: &Path,
) -> Result<(), PlotError> {
    let err = draw_error(path);
    let (mut y0, mut y1) = y_range(&panel.series, panel.x_range).unwrap_or((-1.0, 1.0));
    if panel.include_zero {
        y0 = y0.min(0.0);
        y1 = y1.max(0.0);
    }
    let (x0, x1) = panel.x_range;
    let mut chart = ChartBuilder::on(area)
        .caption(&panel.caption, (FAMILY, 20))
        .margin(12)
        .x_label_area_size(48)
        .y_label_area_size(96)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(|e| err(&e))?;
    let x_fmt = |v: &f64| tick_label(*v, x1 - x0);
    let y_fmt = |v: &f64| tick_label(*v, y1 - y0);
    chart
        .configure_mesh()
        .x_desc(&panel.x_label)
        .y_desc(&panel.y_label)
        .x_label_formatter(&x_fmt)
        .y_label_formatter(&y_fmt)
        .label_style((FAMILY, 15))
        .axis_desc_style((FAMILY, 17))
        .bold_line_style(RGBColor(200, 200, 200).stroke_width(1))
        .light_line_style(RGBColor(238, 238, 238).stroke_width(1))
        .draw()
        .map_err(|e| err(&e))?;
    let mut labelled = false;
    for s in &panel.series {
        let style = s.color.stroke_width(s.width);
        let mut first = true;
        for seg in s.segments(panel.x_range) {
            let anno = if s.dashed {
                chart
                    .draw_series(DashedLineSeries::new(seg, 8, 5, style))
                    .map_err(|e| err(&e))?
            } else {
                chart
                    .draw_series(LineSeries::new(seg, style))
                    .map_err(|e| err(&e))?
            };
            if first && !s.label.is_empty() {
                first = false;
                labelled = true;
                anno.label(&s.label).legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 24, y)], style.stroke_width(3))
                });
            }
        }
    }
    if labelled {
        chart
            .configure_series_labels()
            .position(legend_corner(&panel.series, panel.x_range, (y0, y1)))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font((FAMILY, 16))
            .draw()
            .map_err(|e| err(&e))?;
    } else {
        let (w, h) = area.dim_in_pixel();
        area.draw(&Text::new(
            panel.empty_note.clone(),
            (w as i32 / 2 - 160, h as i32 / 2),
            (FAMILY, 18).into_font().color(&RGBColor(120, 120, 120)),
        ))
        .map_err(|e| err(&e))?;
    }
    Ok(())
}

/// Draws `panels` stacked vertically under `title` into a PNG at `path`.
pub fn draw_panels(path: &Path, title: &str, panels: &[Panel]) -> Result<(), PlotError> {
    ensure_font()?;
    let err = draw_error(path);
    let height = 80 + 400 * panels.len() as u32;
    let root = BitMapBackend::new(path, (1400, height)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let body = root
        .titled(title, (FAMILY, 26).into_font().style(FontStyle::Bold))
        .map_err(|e| err(&e))?;
    for (area, panel) in body.split_evenly((panels.len(), 1)).iter().zip(panels) {
        draw_panel(area, panel, path)?;
    }
    root.present().map_err(|e| err(&e))
}

/// The zoom window: the paper's 7.6–7.8 s where the run reaches it, else its last 0.2 s.
pub fn zoom_window(t_end: f64) -> (f64, f64) {
    if t_end >= PAPER_ZOOM_S.1 {
        PAPER_ZOOM_S
    } else {
        ((t_end - 0.2).max(0.0), t_end.max(1e-3))
    }
}

fn zoom_caption(window: (f64, f64)) -> String {
    if window == PAPER_ZOOM_S {
        "zoom on 7.6–7.8 s (the paper's window)".to_string()
    } else {
        format!(
            "zoom on {:.2}–{:.2} s (the run ends before 7.8 s)",
            window.0, window.1
        )
    }
}

/// The rows of the run's last plant epoch (what the metrics use).
pub fn last_epoch(rows: &[Row]) -> &[Row] {
    let Some(last) = rows.last() else {
        return rows;
    };
    let start = rows
        .iter()
        .rposition(|r| r.epoch != last.epoch)
        .map_or(0, |i| i + 1);
    &rows[start..]
}

fn column(rows: &[Row], f: impl Fn(&Row) -> f64) -> Vec<(f64, f64)> {
    rows.iter().map(|r| (r.t, f(r))).collect()
}

fn controller_column(
    rows: &[Row],
    f: impl Fn(&crate::record::ControllerColumns) -> f64,
) -> Vec<(f64, f64)> {
    rows.iter()
        .map(|r| (r.t, r.controller.as_ref().map_or(f64::NAN, &f)))
        .collect()
}

/// "profile liu · controller afsmc · scenario nominal · inprocess".
pub fn run_label(report: &Report) -> String {
    format!(
        "profile {} · controller {} · scenario {} · {}",
        report.profile, report.controller, report.scenario, report.mode
    )
}

/// Writes the run's figures into `out_dir` and returns them in the order a reader wants
/// them: tracking (fig. 4), control (fig. 5), estimates (fig. 6), sliding variable.
pub fn write_run_plots(
    out_dir: &Path,
    report: &Report,
    rows: &[Row],
) -> Result<Vec<Figure>, PlotError> {
    let rows = last_epoch(rows);
    let Some(last) = rows.last() else {
        return Err(PlotError::Empty {
            path: out_dir.display().to_string(),
            why: "the run has no rows".into(),
        });
    };
    let full = (rows[0].t, last.t.max(rows[0].t + 1e-3));
    let zoom = zoom_window(last.t);
    let who = run_label(report);
    let epoch_note = if last.epoch > 0 {
        format!(" (plant epoch {}, after a restart)", last.epoch)
    } else {
        String::new()
    };
    let x_label = "t (s)".to_string();
    let mut figures = Vec::new();
    let mut emit = |file: &str, caption: String, title: String, panels: Vec<Panel>| {
        let path: PathBuf = out_dir.join(file);
        draw_panels(&path, &title, &panels)?;
        figures.push(Figure {
            file: file.to_string(),
            caption,
        });
        Ok::<(), PlotError>(())
    };
    let two = |caption: &str, y_label: &str, series: Vec<Series>| -> Vec<Panel> {
        [
            (full, format!("{caption}{epoch_note}")),
            (zoom, zoom_caption(zoom)),
        ]
        .into_iter()
        .map(|(x_range, caption)| Panel {
            caption,
            x_label: x_label.clone(),
            y_label: y_label.to_string(),
            x_range,
            series: series.clone(),
            empty_note: "no data".into(),
            include_zero: false,
        })
        .collect()
    };

    let tracking = vec![
        Series::new("x1, angle", PALETTE[0], column(rows, |r| r.x1)),
        Series::new("xd, reference", PALETTE[1], column(rows, |r| r.xd)).dashed(),
    ];
    emit(
        "tracking.png",
        "The angle x1 against the reference xd, over the whole run and zoomed on 7.6–7.8 s \
         (the paper's fig. 4)."
            .into(),
        format!("Tracking x1 vs xd — {who}"),
        two("whole run", "angle (rad)", tracking),
    )?;

    let mut control = vec![Series::new(
        "u, controller output",
        PALETTE[0],
        controller_column(rows, |c| c.u),
    )
    .width(1)];
    if rows.iter().any(|r| {
        r.controller
            .is_some_and(|c| c.u.to_bits() != r.u_applied.to_bits())
    }) {
        control.push(
            Series::new(
                "u applied by the plant",
                PALETTE[3],
                column(rows, |r| r.u_applied),
            )
            .width(1)
            .dashed(),
        );
    }
    emit(
        "control.png",
        "The control input u, over the whole run and zoomed on 7.6–7.8 s, where SMC's \
         chattering shows (the paper's fig. 5)."
            .into(),
        format!("Control input u — {who}"),
        two("whole run", "u (N)", control),
    )?;

    let estimate = if report.controller == "afsmc" {
        ("f_hat, fuzzy estimate", "g_hat, fuzzy estimate")
    } else {
        ("f_hat (SMC: nominal model)", "g_hat (SMC: nominal model)")
    };
    let estimates = vec![
        Panel {
            caption: format!("f_hat against the true f{epoch_note}"),
            x_label: x_label.clone(),
            y_label: "f (rad/s²)".into(),
            x_range: full,
            series: vec![
                Series::new(estimate.0, PALETTE[0], controller_column(rows, |c| c.f_hat)),
                Series::new("f, true (plant)", PALETTE[1], column(rows, |r| r.f)).dashed(),
            ],
            empty_note: "no estimate".into(),
            include_zero: false,
        },
        Panel {
            caption: format!("g_hat against the true g{epoch_note}"),
            x_label: x_label.clone(),
            y_label: "g (rad/(s²·N))".into(),
            x_range: full,
            series: vec![
                Series::new(estimate.1, PALETTE[0], controller_column(rows, |c| c.g_hat)),
                Series::new("g, true (plant)", PALETTE[1], column(rows, |r| r.g)).dashed(),
            ],
            empty_note: "no estimate".into(),
            include_zero: false,
        },
    ];
    emit(
        "estimates.png",
        "The estimates f̂ and ĝ against the plant's true f and g (the paper's fig. 6).".into(),
        format!("Estimates f_hat and g_hat — {who}"),
        estimates,
    )?;

    emit(
        "sliding.png",
        "The sliding variable s = ė + k1·e, over the whole run and zoomed on 7.6–7.8 s.".into(),
        format!("Sliding variable s — {who}"),
        two(
            "whole run",
            "s (rad/s)",
            vec![
                Series::new("s = ė + k1·e", PALETTE[2], controller_column(rows, |c| c.s)).width(1),
            ],
        ),
    )?;
    Ok(figures)
}

/// Lateness histogram of a soak, the timer loop against the probe, log count over
/// lateness (the OSADL latency plot). Each entry is (bin lower edge in µs, count); bins
/// are as wide as the smallest gap between edges.
pub fn plot_lateness_histogram(
    path: &Path,
    title: &str,
    loop_us: &[(f64, u64)],
    probe_us: &[(f64, u64)],
) -> Result<(), PlotError> {
    ensure_font()?;
    let err = draw_error(path);
    let all = loop_us.iter().chain(probe_us);
    let mut edges: Vec<f64> = all.clone().map(|(x, _)| *x).collect();
    edges.sort_by(f64::total_cmp);
    edges.dedup();
    let width = edges
        .windows(2)
        .map(|w| w[1] - w[0])
        .filter(|d| *d > 0.0)
        .fold(f64::INFINITY, f64::min);
    let width = if width.is_finite() { width } else { 1.0 };
    let max_count = all.clone().map(|(_, c)| *c).max().unwrap_or(0);
    let (Some(x0), Some(x1)) = (edges.first(), edges.last()) else {
        return Err(PlotError::Empty {
            path: path.display().to_string(),
            why: "no histogram bins".into(),
        });
    };
    let (x0, x1) = (x0.min(0.0), x1 + width);
    let y_top = (max_count.max(1) as f64) * 3.0;

    let root = BitMapBackend::new(path, (1400, 800)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, (FAMILY, 24).into_font().style(FontStyle::Bold))
        .margin(16)
        .x_label_area_size(56)
        .y_label_area_size(96)
        .build_cartesian_2d(x0..x1, (0.5f64..y_top).log_scale())
        .map_err(|e| err(&e))?;
    let x_fmt = |v: &f64| tick_label(*v, x1 - x0);
    let y_fmt = |v: &f64| format!("{v:.0e}");
    chart
        .configure_mesh()
        .x_desc("lateness: wake − deadline (µs)")
        .y_desc("ticks (log scale)")
        .x_label_formatter(&x_fmt)
        .y_label_formatter(&y_fmt)
        .label_style((FAMILY, 15))
        .axis_desc_style((FAMILY, 17))
        .bold_line_style(RGBColor(200, 200, 200).stroke_width(1))
        .light_line_style(RGBColor(238, 238, 238).stroke_width(1))
        .draw()
        .map_err(|e| err(&e))?;
    for (label, bins, color) in [
        ("control loop", loop_us, PALETTE[0]),
        ("timer probe (same run)", probe_us, PALETTE[1]),
    ] {
        if bins.is_empty() {
            continue;
        }
        let total: u64 = bins.iter().map(|(_, c)| c).sum();
        let mut sorted: Vec<(f64, u64)> = bins.to_vec();
        sorted.sort_by(|a, b| a.0.total_cmp(&b.0));
        // A step outline; empty bins drop to the floor so the two outlines stay readable.
        let floor = 0.5;
        let mut outline = vec![(sorted[0].0, floor)];
        for (edge, count) in &sorted {
            let y = if *count == 0 { floor } else { *count as f64 };
            outline.push((*edge, y));
            outline.push((*edge + width, y));
        }
        if let Some(&(x, _)) = outline.last() {
            outline.push((x, floor));
        }
        let style = color.stroke_width(2);
        chart
            .draw_series(LineSeries::new(outline, style))
            .map_err(|e| err(&e))?
            .label(format!("{label}, {total} ticks"))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], style));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font((FAMILY, 16))
        .draw()
        .map_err(|e| err(&e))?;
    root.present().map_err(|e| err(&e))
}

/// The maximum lateness of each minute of a soak, loop and probe. Each entry is
/// (minute since the start, maximum lateness in µs).
pub fn plot_per_minute_maxima(
    path: &Path,
    title: &str,
    loop_max_us: &[(f64, f64)],
    probe_max_us: &[(f64, f64)],
) -> Result<(), PlotError> {
    ensure_font()?;
    if loop_max_us.is_empty() && probe_max_us.is_empty() {
        return Err(PlotError::Empty {
            path: path.display().to_string(),
            why: "no per-minute maxima".into(),
        });
    }
    let last_minute = loop_max_us
        .iter()
        .chain(probe_max_us)
        .map(|(m, _)| *m)
        .fold(0.0, f64::max);
    let mut series = vec![Series::new(
        "control loop, max per minute",
        PALETTE[0],
        loop_max_us.to_vec(),
    )];
    if !probe_max_us.is_empty() {
        series.push(
            Series::new(
                "timer probe, max per minute",
                PALETTE[1],
                probe_max_us.to_vec(),
            )
            .dashed(),
        );
    }
    let mut panel = Panel {
        caption: String::new(),
        x_label: "time since start (min)".into(),
        y_label: "max lateness (µs)".into(),
        x_range: (0.0, last_minute.max(1.0)),
        series,
        empty_note: "no data".into(),
        include_zero: false,
    };
    // A maximum is read against zero, not against the smallest maximum.
    panel.include_zero = true;
    let err = draw_error(path);
    let root = BitMapBackend::new(path, (1400, 700)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let body = root
        .titled(title, (FAMILY, 24).into_font().style(FontStyle::Bold))
        .map_err(|e| err(&e))?;
    draw_panel(&body, &panel, path)?;
    root.present().map_err(|e| err(&e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tick_labels_stay_short() {
        assert_eq!(tick_label(0.0, 1.0), "0");
        assert_eq!(tick_label(-1e-19, 1e-3), "0");
        assert_eq!(tick_label(0.25, 1.0), "0.25");
        assert_eq!(tick_label(12.5, 50.0), "12.5");
        assert_eq!(tick_label(1.5e-5, 1e-4), "1.50e-5");
    }

    #[test]
    fn zoom_is_the_papers_window_when_the_run_reaches_it() {
        assert_eq!(zoom_window(20.0), (7.6, 7.8));
        let (a, b) = zoom_window(1.0);
        assert!((a - 0.8).abs() < 1e-12 && (b - 1.0).abs() < 1e-12);
    }

    #[test]
    fn segments_break_at_gaps_and_keep_the_window() {
        let s = Series::new(
            "x",
            PALETTE[0],
            vec![
                (0.0, 1.0),
                (1.0, f64::NAN),
                (2.0, 2.0),
                (3.0, 3.0),
                (9.0, 1.0),
            ],
        );
        let segs = s.segments((0.0, 5.0));
        assert_eq!(segs, vec![vec![(0.0, 1.0)], vec![(2.0, 2.0), (3.0, 3.0)]]);
    }
}
