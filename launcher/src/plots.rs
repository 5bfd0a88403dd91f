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

/// One entry of a legend: a short stroke in the series' style and its label.
#[derive(Clone, Debug, PartialEq)]
struct LegendEntry {
    label: String,
    color: RGBColor,
    width: u32,
    dashed: bool,
}

impl LegendEntry {
    fn of(s: &Series) -> Self {
        Self {
            label: s.label.clone(),
            color: s.color,
            width: s.width,
            dashed: s.dashed,
        }
    }
}

/// Height of one legend line, px.
const LEGEND_LINE: u32 = 26;
/// The stroke drawn before each label and the gaps around it, px.
const LEGEND_STROKE: i32 = 28;
const LEGEND_GAP: i32 = 10;
const LEGEND_SPACING: i32 = 32;

/// Where each entry of a legend goes in a strip `width` px wide that starts at `left`:
/// (line, x) per entry, left to right, wrapping to a new line when the next would not
/// fit. `text_width` measures a label.
fn legend_layout(
    entries: &[LegendEntry],
    left: i32,
    width: i32,
    text_width: impl Fn(&str) -> i32,
) -> Vec<(u32, i32)> {
    let mut out = Vec::with_capacity(entries.len());
    let (mut line, mut x) = (0u32, left);
    for e in entries {
        let w = LEGEND_STROKE + LEGEND_GAP + text_width(&e.label);
        if x > left && x + w > left + width {
            line += 1;
            x = left;
        }
        out.push((line, x));
        x += w + LEGEND_SPACING;
    }
    out
}

/// How many lines the legend of `entries` takes in `area` from `left` on.
fn legend_lines<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    entries: &[LegendEntry],
    left: i32,
) -> u32 {
    if entries.is_empty() {
        return 0;
    }
    let width = area.dim_in_pixel().0 as i32 - left - 12;
    let font = (FAMILY, 16).into_font();
    legend_layout(entries, left, width, |t| {
        area.estimate_text_size(t, &TextStyle::from(font.clone()))
            .map_or(8 * t.len() as i32, |(w, _)| w as i32)
    })
    .last()
    .map_or(0, |(line, _)| line + 1)
}

/// Draws the legend of `entries` in `area`, a strip of its own above the chart, so no
/// label ever covers the data. `left` lines it up with the chart's plotting area.
fn draw_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    entries: &[LegendEntry],
    left: i32,
    path: &Path,
) -> Result<(), PlotError> {
    let err = draw_error(path);
    let width = area.dim_in_pixel().0 as i32 - left - 12;
    let font = (FAMILY, 16).into_font();
    let at = legend_layout(entries, left, width, |t| {
        area.estimate_text_size(t, &TextStyle::from(font.clone()))
            .map_or(8 * t.len() as i32, |(w, _)| w as i32)
    });
    for (e, (line, x)) in entries.iter().zip(at) {
        let y = (line * LEGEND_LINE + LEGEND_LINE / 2) as i32;
        let style = e.color.stroke_width(e.width.max(3));
        let segments: &[(i32, i32)] = if e.dashed {
            &[(0, 9), (15, LEGEND_STROKE - 4)]
        } else {
            &[(0, LEGEND_STROKE - 4)]
        };
        for &(a, b) in segments {
            area.draw(&PathElement::new(vec![(x + a, y), (x + b, y)], style))
                .map_err(|e| err(&e))?;
        }
        area.draw(&Text::new(
            e.label.clone(),
            (x + LEGEND_STROKE + LEGEND_GAP - 4, y - 9),
            font.clone(),
        ))
        .map_err(|e| err(&e))?;
    }
    Ok(())
}

/// Splits `area` into a legend strip on top (lines enough for `entries`) and the rest.
fn with_legend_strip<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    entries: &[LegendEntry],
    left: i32,
) -> (Option<DrawingArea<DB, Shift>>, DrawingArea<DB, Shift>) {
    let lines = legend_lines(area, entries, left);
    if lines == 0 {
        return (None, area.clone());
    }
    let (strip, rest) = area.split_vertically(lines * LEGEND_LINE + 6);
    (Some(strip), rest)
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
    // Only series with a point in view get an entry (a dashed one shows dashed).
    let entries: Vec<LegendEntry> = panel
        .series
        .iter()
        .filter(|s| !s.label.is_empty() && !s.segments(panel.x_range).is_empty())
        .map(LegendEntry::of)
        .collect();
    let titled = area
        .titled(&panel.caption, (FAMILY, 20))
        .map_err(|e| err(&e))?;
    // The legend above the plotting area, lined up with it: never over the data.
    let (strip, chart_area) = with_legend_strip(&titled, &entries, 12 + 96);
    if let Some(strip) = &strip {
        draw_legend(strip, &entries, 12 + 96, path)?;
    }
    let mut chart = ChartBuilder::on(&chart_area)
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
    for s in &panel.series {
        let style = s.color.stroke_width(s.width);
        for seg in s.segments(panel.x_range) {
            if s.dashed {
                chart
                    .draw_series(DashedLineSeries::new(seg, 8, 5, style))
                    .map_err(|e| err(&e))?;
            } else {
                chart
                    .draw_series(LineSeries::new(seg, style))
                    .map_err(|e| err(&e))?;
            }
        }
    }
    if entries.is_empty() {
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

/// Draws `panels` stacked vertically under `title` into a PNG at `path`; a PNG that
/// could not be written whole (a full disk) is removed, not left cut.
pub fn draw_panels(path: &Path, title: &str, panels: &[Panel]) -> Result<(), PlotError> {
    let result = draw_panels_inner(path, title, panels);
    if result.is_err() {
        let _ = std::fs::remove_file(path);
    }
    result
}

fn draw_panels_inner(path: &Path, title: &str, panels: &[Panel]) -> Result<(), PlotError> {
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
    let mut tracking_panels = two("whole run", "angle (rad)", tracking);
    // The error after the start-up transient, on the report's max |e| after 2 s: at the
    // scale of the angle it would be a flat line.
    let settled_from = if last.t > 2.0 + rows[0].t {
        rows[0].t + 2.0
    } else {
        rows[0].t
    };
    let settled: Vec<Row> = rows
        .iter()
        .filter(|r| r.t >= settled_from)
        .copied()
        .collect();
    tracking_panels.push(Panel {
        caption: format!(
            "tracking error e = xd − x1 from {settled_from:.0} s on (after the start-up \
             transient){epoch_note}"
        ),
        x_label: x_label.clone(),
        y_label: "e (mrad)".into(),
        x_range: full,
        series: vec![
            Series::new("e = xd − x1", PALETTE[3], column(&settled, |r| r.e * 1e3)).width(1),
        ],
        empty_note: "no data".into(),
        include_zero: true,
    });
    emit(
        "tracking.png",
        "The angle x1 against the reference xd, over the whole run and zoomed on 7.6–7.8 s \
         (the paper's fig. 4), and the tracking error once the start-up transient is over."
            .into(),
        format!("Tracking x1 vs xd — {who}"),
        tracking_panels,
    )?;

    // A chattering u is a band of thin lines; a smooth one reads better thicker.
    let chatters = report
        .tracking
        .u_total_variation_per_s
        .is_some_and(|tv| tv > 100.0);
    let mut control = vec![Series::new(
        "u, controller output",
        PALETTE[0],
        controller_column(rows, |c| c.u),
    )
    .width(if chatters { 1 } else { 2 })];
    let period_s = report.period_ns as f64 * 1e-9;
    let differs = |r: &Row| {
        r.controller
            .is_none_or(|c| c.u.to_bits() != r.u_applied.to_bits())
    };
    if rows.iter().any(differs) {
        // What the plant integrated over [t, t + T] where it is not the controller's u of
        // the tick (a missed deadline's fallback, a delay): drawn as the held steps.
        let mut steps = Vec::new();
        for r in rows {
            if differs(r) {
                steps.push((r.t, r.u_applied));
                steps.push((r.t + period_s, r.u_applied));
            } else if steps.last().is_some_and(|p: &(f64, f64)| p.1.is_finite()) {
                steps.push((r.t, f64::NAN));
            }
        }
        control.push(Series::new(
            "u applied by the plant where it differs (missed deadline)",
            PALETTE[3],
            steps,
        ));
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

    // The cart, where the plant sent it: its position against its target and the track.
    if report.cart.seen {
        let mut series = vec![
            Series::new("x3, cart position", PALETTE[0], column(rows, |r| r.x3)),
            Series::new(
                "x3d, the cart's target",
                PALETTE[1],
                controller_column(rows, |c| c.x3d),
            )
            .dashed(),
        ];
        let track = report
            .config
            .pointer("/plant/track-half-length-m")
            .and_then(serde_json::Value::as_f64)
            .filter(|l| *l > 0.0);
        if let Some(l) = track {
            for (sign, label) in [(1.0, "end of the track"), (-1.0, "")] {
                series.push(
                    Series::new(
                        label,
                        PALETTE[3],
                        vec![(full.0, sign * l), (full.1, sign * l)],
                    )
                    .width(1),
                );
            }
        }
        emit(
            "cart.png",
            "The cart's position x3 on its track against its target x3d (where an outer loop \
             set one) and the track's ends (where the track is finite)."
                .into(),
            format!("Cart position x3 — {who}"),
            vec![Panel {
                caption: format!("whole run{epoch_note}"),
                x_label: x_label.clone(),
                y_label: "x3 (m)".into(),
                x_range: full,
                series,
                empty_note: "no cart".into(),
                include_zero: true,
            }],
        )?;
    }
    Ok(figures)
}

/// The ratio between the edges of the soak histograms' buckets: `Hist::buckets_us`
/// iterates HDR buckets logarithmically, each 25 % wider than the one before.
pub const SOAK_BUCKET_RATIO: f64 = 1.25;

/// A reference line across a chart: a budget, the period.
#[derive(Clone, Debug, PartialEq)]
pub struct Marker {
    pub label: String,
    /// Where it crosses the axis, in the axis' unit.
    pub at: f64,
}

/// What a soak's plots are drawn from: the same fields `soak.json` holds.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SoakSeries {
    /// "10 min soak · 1000 Hz · no load threads": the figures' subtitle.
    pub label: String,
    /// (bucket upper edge in µs, count), buckets [`SOAK_BUCKET_RATIO`] apart.
    pub loop_histogram_us: Vec<(f64, u64)>,
    pub probe_histogram_us: Vec<(f64, u64)>,
    /// The maximum lateness of each minute, µs.
    pub loop_per_minute_max_us: Vec<f64>,
    pub probe_per_minute_max_us: Vec<f64>,
    /// How long the soak ran (the last minute may be partial).
    pub duration_s: f64,
    pub period_us: f64,
    /// The loop's tick-lateness p99 budget, µs.
    pub lateness_p99_budget_us: f64,
}

impl SoakSeries {
    /// From the soak's report, as `afsmc soak` writes it.
    pub fn new(config: &afsmc_config::Config, soak: &crate::soak::SoakReport) -> Self {
        let load = match soak.environment.load_threads {
            0 => "no load".to_string(),
            1 => "1 busy thread as load".to_string(),
            n => format!("{n} busy threads as load"),
        };
        Self {
            label: format!(
                "{} soak at {:.0} Hz, {load}, {}",
                duration_label(soak.report.duration_s),
                1e9 / soak.report.period_ns as f64,
                soak.environment.scheduling
            ),
            loop_histogram_us: soak.lateness_histogram_us.clone(),
            probe_histogram_us: soak.probe_histogram_us.clone(),
            loop_per_minute_max_us: soak.per_minute_max_lateness_us.clone(),
            probe_per_minute_max_us: soak.per_minute_max_probe_us.clone(),
            duration_s: soak.report.duration_s,
            period_us: soak.report.period_ns as f64 / 1e3,
            lateness_p99_budget_us: config.soak.lateness_p99_budget_us,
        }
    }
}

/// "10 min", "1 h 30 min", "45 s".
fn duration_label(seconds: f64) -> String {
    let s = seconds.round() as u64;
    match (s / 3600, (s % 3600) / 60, s % 60) {
        (0, 0, sec) => format!("{sec} s"),
        (0, m, 0) => format!("{m} min"),
        (0, m, sec) => format!("{m} min {sec} s"),
        (h, 0, _) => format!("{h} h"),
        (h, m, _) => format!("{h} h {m} min"),
    }
}

/// A log-axis tick label: 1, 10, 100, 1000, 10000; 0.5 below 1.
fn log_tick_label(v: f64) -> String {
    if v >= 1.0 {
        format!("{v:.0}")
    } else {
        format!("{v}")
    }
}

/// The largest of a soak's per-minute maxima: its true largest lateness (each minute's
/// maximum is of the raw values, not of histogram buckets). None when nothing was recorded.
fn true_max(per_minute_max_us: &[f64]) -> Option<f64> {
    per_minute_max_us
        .iter()
        .copied()
        .filter(|v| v.is_finite())
        .reduce(f64::max)
}

/// " (worst 47841 µs, in minute 2)": the largest of the per-minute maxima and its
/// minute, for the per-minute figure's legend; empty when there is none.
fn worst_of_minutes(maxima: &[f64]) -> String {
    maxima
        .iter()
        .enumerate()
        .filter(|(_, v)| v.is_finite())
        .max_by(|a, b| a.1.total_cmp(b.1))
        .map_or(String::new(), |(minute, v)| {
            format!(" (worst {v:.0} µs, in minute {})", minute + 1)
        })
}

/// "control loop: 50001 ticks, worst 47841 µs": the histogram legend of one series, its
/// worst the true largest lateness (`worst_us`), not the edge of the bucket it fell in.
fn histogram_label(label: &str, bins: &[(f64, u64)], worst_us: Option<f64>) -> String {
    let total: u64 = bins.iter().filter(|(x, _)| *x > 0.0).map(|(_, c)| c).sum();
    let worst = match worst_us {
        Some(w) => format!("worst {w:.0} µs"),
        None => "worst not recorded".into(),
    };
    format!("{label}: {total} ticks, {worst}")
}

/// Writes `lateness-histogram.png` and `lateness-per-minute.png` into a soak's folder.
pub fn write_soak_plots(out_dir: &Path, soak: &SoakSeries) -> Result<Vec<Figure>, PlotError> {
    let markers_x = vec![
        Marker {
            label: format!("p99 budget {} µs", soak.lateness_p99_budget_us),
            at: soak.lateness_p99_budget_us,
        },
        Marker {
            label: format!("one period, {} µs", soak.period_us),
            at: soak.period_us,
        },
    ];
    plot_lateness_histogram(
        &out_dir.join("lateness-histogram.png"),
        &format!(
            "Tick lateness, control loop and timer probe — {}",
            soak.label
        ),
        &soak.loop_histogram_us,
        &soak.probe_histogram_us,
        (
            true_max(&soak.loop_per_minute_max_us),
            true_max(&soak.probe_per_minute_max_us),
        ),
        &markers_x,
    )?;
    plot_per_minute_maxima(
        &out_dir.join("lateness-per-minute.png"),
        &format!("Largest tick lateness of each minute — {}", soak.label),
        &soak.loop_per_minute_max_us,
        &soak.probe_per_minute_max_us,
        soak.duration_s / 60.0,
        &markers_x[1..],
    )?;
    Ok(vec![
        Figure {
            file: "lateness-histogram.png".into(),
            caption: "How late each tick woke, the control loop against the bare timer probe \
                      on the same CPU in the same run: ticks per bucket on a log scale (the \
                      OSADL latency plot); buckets are 25 % wide, so both axes are logarithmic."
                .into(),
        },
        Figure {
            file: "lateness-per-minute.png".into(),
            caption: "The largest lateness of each minute, loop and probe: drift, and stalls \
                      of the machine that both see."
                .into(),
        },
    ])
}

/// The lateness histogram of a soak, control loop and timer probe on one chart, ticks per
/// bucket on a log scale over lateness (the OSADL latency plot). Each entry is (bucket
/// upper edge in µs, count), buckets [`SOAK_BUCKET_RATIO`] apart as `Hist::buckets_us`
/// gives them, so the lateness axis is logarithmic too and every bucket is as wide.
/// `markers` are vertical lines (the budget, the period). `worst_us` are the true largest
/// lateness of the loop and of the probe (not a bucket's edge), for the legend.
pub fn plot_lateness_histogram(
    path: &Path,
    title: &str,
    loop_us: &[(f64, u64)],
    probe_us: &[(f64, u64)],
    worst_us: (Option<f64>, Option<f64>),
    markers: &[Marker],
) -> Result<(), PlotError> {
    ensure_font()?;
    let err = draw_error(path);
    let all = || {
        loop_us
            .iter()
            .chain(probe_us)
            .filter(|(x, c)| *c > 0 && *x > 0.0)
    };
    let lo = all()
        .map(|(x, _)| x / SOAK_BUCKET_RATIO)
        .fold(f64::INFINITY, f64::min);
    let hi = all().map(|(x, _)| *x).fold(0.0, f64::max);
    let max_count = all().map(|(_, c)| *c).max().unwrap_or(0);
    if !lo.is_finite() || max_count == 0 {
        return Err(PlotError::Empty {
            path: path.display().to_string(),
            why: "no histogram bins".into(),
        });
    }
    // The markers stay in view: the period is where lateness becomes a miss.
    let hi_view = markers.iter().map(|m| m.at).fold(hi, f64::max);
    let (x0, x1) = (lo / 1.5, hi_view * 1.5);
    let (y0, y1) = (0.5, max_count as f64 * 4.0);

    let series = [
        (
            "control loop (plant wake-up)",
            loop_us,
            PALETTE[0],
            worst_us.0,
        ),
        (
            "timer probe (bare OS timer, same CPU, same run)",
            probe_us,
            PALETTE[1],
            worst_us.1,
        ),
    ];
    let entries: Vec<LegendEntry> = series
        .iter()
        .filter(|(_, bins, _, _)| bins.iter().any(|(x, c)| *c > 0 && *x > 0.0))
        .map(|(label, bins, color, worst)| LegendEntry {
            label: histogram_label(label, bins, *worst),
            color: *color,
            width: 2,
            dashed: false,
        })
        .collect();

    let root = BitMapBackend::new(path, (1400, 800)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let body = root
        .titled(title, (FAMILY, 24).into_font().style(FontStyle::Bold))
        .map_err(|e| err(&e))?;
    // The legend in a strip of its own above the chart: never over the data.
    let (strip, body) = with_legend_strip(&body, &entries, 16 + 110);
    if let Some(strip) = &strip {
        draw_legend(strip, &entries, 16 + 110, path)?;
    }
    let mut chart = ChartBuilder::on(&body)
        .margin(16)
        .x_label_area_size(56)
        .y_label_area_size(110)
        .build_cartesian_2d((x0..x1).log_scale(), (y0..y1).log_scale())
        .map_err(|e| err(&e))?;
    chart
        .configure_mesh()
        .x_desc("lateness: wake-up − deadline (µs, log scale)")
        .y_desc("ticks per bucket (log scale)")
        .x_label_formatter(&|v: &f64| log_tick_label(*v))
        .y_label_formatter(&|v: &f64| log_tick_label(*v))
        .label_style((FAMILY, 15))
        .axis_desc_style((FAMILY, 17))
        .bold_line_style(RGBColor(200, 200, 200).stroke_width(1))
        .light_line_style(RGBColor(238, 238, 238).stroke_width(1))
        .draw()
        .map_err(|e| err(&e))?;
    let grey = RGBColor(90, 90, 90);
    for m in markers.iter().filter(|m| m.at > x0 && m.at < x1) {
        chart
            .draw_series(DashedLineSeries::new(
                vec![(m.at, y0), (m.at, y1)],
                6,
                6,
                grey.stroke_width(1),
            ))
            .map_err(|e| err(&e))?;
        // The label just right of the line, a decade and a half below the top, above
        // where a tail usually runs.
        chart
            .draw_series(std::iter::once(Text::new(
                m.label.clone(),
                (m.at * 1.04, y1 / 30.0),
                (FAMILY, 15).into_font().color(&grey),
            )))
            .map_err(|e| err(&e))?;
    }
    for (_, bins, color, _) in series {
        let mut sorted: Vec<(f64, u64)> = bins
            .iter()
            .copied()
            .filter(|(x, c)| *c > 0 && *x > 0.0)
            .collect();
        if sorted.is_empty() {
            continue;
        }
        sorted.sort_by(|a, b| a.0.total_cmp(&b.0));
        // A step outline; between buckets that are not neighbours it drops to the floor.
        let mut outline: Vec<(f64, f64)> = Vec::with_capacity(4 * sorted.len());
        let mut previous_upper: Option<f64> = None;
        for &(upper, count) in &sorted {
            let lower = upper / SOAK_BUCKET_RATIO;
            let adjacent = previous_upper.is_some_and(|p| (lower / p - 1.0).abs() < 0.02);
            if !adjacent {
                if let Some(p) = previous_upper {
                    outline.push((p, y0));
                }
                outline.push((lower, y0));
            }
            outline.push((lower, count as f64));
            outline.push((upper, count as f64));
            previous_upper = Some(upper);
        }
        if let Some(p) = previous_upper {
            outline.push((p, y0));
        }
        let style = color.stroke_width(2);
        chart
            .draw_series(LineSeries::new(outline, style))
            .map_err(|e| err(&e))?;
    }
    root.present().map_err(|e| err(&e))
}

/// The largest lateness of each minute of a soak, loop and probe, on a log scale (a stall
/// of the machine is a thousand times the usual). `minutes` is the soak's length: a last,
/// partial minute is drawn as long as it was. `markers` are horizontal lines.
pub fn plot_per_minute_maxima(
    path: &Path,
    title: &str,
    loop_max_us: &[f64],
    probe_max_us: &[f64],
    minutes: f64,
    markers: &[Marker],
) -> Result<(), PlotError> {
    ensure_font()?;
    let err = draw_error(path);
    let steps = |maxima: &[f64]| -> Vec<(f64, f64)> {
        let mut out = Vec::with_capacity(2 * maxima.len());
        for (i, &v) in maxima.iter().enumerate() {
            let (a, b) = (i as f64, (i as f64 + 1.0).min(minutes.max(i as f64)));
            if v > 0.0 && v.is_finite() && b > a {
                out.push((a, v));
                out.push((b, v));
            }
        }
        out
    };
    let (loop_steps, probe_steps) = (steps(loop_max_us), steps(probe_max_us));
    let values = || loop_steps.iter().chain(&probe_steps).map(|p| p.1);
    let lo = values().fold(f64::INFINITY, f64::min);
    let hi = values().fold(0.0, f64::max);
    if !lo.is_finite() {
        return Err(PlotError::Empty {
            path: path.display().to_string(),
            why: "no per-minute maxima".into(),
        });
    }
    let hi_view = markers.iter().map(|m| m.at).fold(hi, f64::max);
    let lo_view = markers.iter().map(|m| m.at).fold(lo, f64::min);
    let x1 = loop_steps
        .iter()
        .chain(&probe_steps)
        .map(|p| p.0)
        .fold(1.0, f64::max);

    // The legend gives each line's true largest lateness, and the minute it came in.
    let worst = worst_of_minutes;
    let series = [
        (
            format!("control loop, largest per minute{}", worst(loop_max_us)),
            loop_steps,
            PALETTE[0],
            false,
        ),
        (
            format!("timer probe, largest per minute{}", worst(probe_max_us)),
            probe_steps,
            PALETTE[1],
            true,
        ),
    ];
    let entries: Vec<LegendEntry> = series
        .iter()
        .filter(|(_, points, _, _)| !points.is_empty())
        .map(|(label, _, color, dashed)| LegendEntry {
            label: label.clone(),
            color: *color,
            width: 2,
            dashed: *dashed,
        })
        .collect();

    let root = BitMapBackend::new(path, (1400, 700)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let body = root
        .titled(title, (FAMILY, 24).into_font().style(FontStyle::Bold))
        .map_err(|e| err(&e))?;
    // The legend in a strip of its own above the chart: never over the data.
    let (strip, body) = with_legend_strip(&body, &entries, 16 + 110);
    if let Some(strip) = &strip {
        draw_legend(strip, &entries, 16 + 110, path)?;
    }
    let mut chart = ChartBuilder::on(&body)
        .margin(16)
        .x_label_area_size(56)
        .y_label_area_size(110)
        .build_cartesian_2d(0.0..x1, (lo_view / 2.0..hi_view * 3.0).log_scale())
        .map_err(|e| err(&e))?;
    chart
        .configure_mesh()
        .x_desc("time since the start (min); one step per minute")
        .y_desc("largest lateness in the minute (µs, log scale)")
        .x_label_formatter(&|v: &f64| tick_label(*v, x1))
        .y_label_formatter(&|v: &f64| log_tick_label(*v))
        .label_style((FAMILY, 15))
        .axis_desc_style((FAMILY, 17))
        .bold_line_style(RGBColor(200, 200, 200).stroke_width(1))
        .light_line_style(RGBColor(238, 238, 238).stroke_width(1))
        .draw()
        .map_err(|e| err(&e))?;
    let grey = RGBColor(90, 90, 90);
    for m in markers {
        chart
            .draw_series(DashedLineSeries::new(
                vec![(0.0, m.at), (x1, m.at)],
                6,
                6,
                grey.stroke_width(1),
            ))
            .map_err(|e| err(&e))?;
        chart
            .draw_series(std::iter::once(Text::new(
                m.label.clone(),
                (x1 * 0.01, m.at * 1.25),
                (FAMILY, 15).into_font().color(&grey),
            )))
            .map_err(|e| err(&e))?;
    }
    for (_, points, color, dashed) in series {
        if points.is_empty() {
            continue;
        }
        let style = color.stroke_width(2);
        // A staircase: each minute's maximum held over the whole minute.
        if dashed {
            chart
                .draw_series(DashedLineSeries::new(points, 8, 5, style))
                .map_err(|e| err(&e))?;
        } else {
            chart
                .draw_series(LineSeries::new(points, style))
                .map_err(|e| err(&e))?;
        }
    }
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

    fn entry(label: &str) -> LegendEntry {
        LegendEntry {
            label: label.into(),
            color: PALETTE[0],
            width: 2,
            dashed: false,
        }
    }

    #[test]
    fn a_legend_wraps_within_its_strip() {
        // Every label 10 px per character: entries of 38 + 100 px and 32 px between.
        let entries: Vec<_> = (0..5).map(|_| entry("0123456789")).collect();
        let at = legend_layout(&entries, 100, 400, |t| 10 * t.len() as i32);
        assert_eq!(at, vec![(0, 100), (0, 270), (1, 100), (1, 270), (2, 100)]);
        for (line, x) in &at {
            assert!(
                *x + 138 <= 100 + 400,
                "line {line}: entry at {x} runs past the strip"
            );
        }
        // An entry wider than the strip gets a line of its own, not an empty one before.
        let at = legend_layout(&[entry(&"x".repeat(80))], 100, 400, |t| 10 * t.len() as i32);
        assert_eq!(at, vec![(0, 100)]);
    }

    #[test]
    fn the_soak_legend_gives_the_true_maximum_not_a_bucket_edge() {
        // The soak of the issue: maxima 47,841 µs (loop) and 48,071 µs (probe), which a
        // 25 % bucket reports as ≤ 56,052 µs.
        assert_eq!(true_max(&[120.0, 47_841.0, 300.0]), Some(47_841.0));
        assert_eq!(true_max(&[48_071.0, 0.0]), Some(48_071.0));
        assert_eq!(true_max(&[]), None);
        let bins = [(10.0, 50_000), (56_052.0, 1)];
        assert_eq!(
            histogram_label("control loop", &bins, true_max(&[120.0, 47_841.0])),
            "control loop: 50001 ticks, worst 47841 µs"
        );
        assert_eq!(
            worst_of_minutes(&[48_071.0, 90.0]),
            " (worst 48071 µs, in minute 1)"
        );
        let dir = std::env::temp_dir().join(format!("afsmc-soak-plots-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let soak = SoakSeries {
            label: "test".into(),
            loop_histogram_us: vec![(10.0, 50_000), (56_052.0, 1)],
            probe_histogram_us: vec![(8.0, 50_000), (56_052.0, 1)],
            loop_per_minute_max_us: vec![120.0, 47_841.0],
            probe_per_minute_max_us: vec![48_071.0, 90.0],
            duration_s: 120.0,
            period_us: 1000.0,
            lateness_p99_budget_us: 200.0,
        };
        let figures = write_soak_plots(&dir, &soak).unwrap();
        assert_eq!(figures.len(), 2);
        for f in figures {
            assert!(
                dir.join(&f.file).metadata().unwrap().len() > 1000,
                "{}",
                f.file
            );
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
