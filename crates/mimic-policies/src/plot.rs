//! Small SVG charts a person can read: axes with ticks at round numbers and their units, a log
//! axis labelled by decades, a legend under each panel (never over the data), panels laid out
//! in a grid. Used for the loss curve of a run, predicted against demonstrated actions, the
//! success rate by checkpoint, and the report page.

use std::fmt::Write as _;
use std::path::Path;

/// One named series of `(x, y)` points.
#[derive(Debug, Clone, Default)]
pub struct Series {
    /// Legend text.
    pub name: String,
    /// Points.
    pub points: Vec<(f64, f64)>,
    /// Dashed line.
    pub dashed: bool,
    /// A dot at each point (a series of one point always gets one).
    pub markers: bool,
}

impl Series {
    /// A solid line.
    pub fn line(name: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        Self { name: name.into(), points, ..Self::default() }
    }

    /// A dashed line.
    pub fn dashed(name: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        Self { name: name.into(), points, dashed: true, markers: false }
    }

    /// A line with a dot at each point.
    pub fn dotted(name: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        Self { name: name.into(), points, dashed: false, markers: true }
    }
}

/// One chart: its series over labelled axes.
#[derive(Debug, Clone, Default)]
pub struct Panel {
    /// Title above the chart.
    pub title: String,
    /// The x axis's quantity and unit, e.g. "step".
    pub x_label: String,
    /// The y axis's quantity and unit, e.g. "loss (MSE, normalized)".
    pub y_label: String,
    /// The lines.
    pub series: Vec<Series>,
    /// A log-scale y axis (points at or below zero are left out).
    pub log_y: bool,
    /// Fixed y range (e.g. `(0, 1)` for a rate); otherwise the data's, widened to round ticks.
    pub y_range: Option<(f64, f64)>,
}

/// Colours of the series, in order (a colour-blind-safe palette).
pub const COLOURS: [&str; 8] = ["#0072b2", "#d55e00", "#009e73", "#cc79a7", "#e69f00", "#56b4e9", "#000000", "#f0e442"];

const PANEL_H: f64 = 268.0;
const LEFT: f64 = 66.0;
const RIGHT: f64 = 16.0;
const TOP: f64 = 26.0;
const AXIS_BOTTOM: f64 = 58.0;
const LEGEND_ROW: f64 = 16.0;

/// Renders `panels` into one SVG document, `columns` to a row (at least 1), under `title`.
pub fn figure(title: &str, panels: &[Panel], columns: usize) -> String {
    let columns = columns.clamp(1, panels.len().max(1));
    let panel_w = if columns == 1 { 760.0 } else { (1200.0 / columns as f64).max(300.0) };
    let w = panel_w * columns as f64;
    // Each row of the grid is as tall as its tallest legend needs.
    let rows: Vec<&[Panel]> = panels.chunks(columns).collect();
    let row_h: Vec<f64> = rows.iter().map(|r| PANEL_H + (r.iter().map(|p| legend_rows(p, panel_w)).max().unwrap_or(1) - 1) as f64 * LEGEND_ROW).collect();
    let h = 34.0 + row_h.iter().sum::<f64>();
    let mut s = String::new();
    let _ = writeln!(s, r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="sans-serif" font-size="11">"#);
    let _ = writeln!(s, r#"<rect width="100%" height="100%" fill="white"/><text x="10" y="21" font-size="15" font-weight="bold">{}</text>"#, escape(title));
    let mut top = 34.0;
    for (ri, row) in rows.iter().enumerate() {
        for (ci, p) in row.iter().enumerate() {
            draw_panel(&mut s, p, panel_w * ci as f64, top, panel_w);
        }
        top += row_h[ri];
    }
    s.push_str("</svg>\n");
    s
}

/// Panels stacked in one column under `title`, all with the same log or linear y axis.
pub fn svg(title: &str, panels: &[(String, Vec<Series>)], log_y: bool) -> String {
    let panels: Vec<Panel> = panels.iter().map(|(label, series)| Panel { title: String::new(), x_label: label.clone(), y_label: String::new(), series: series.clone(), log_y, y_range: None }).collect();
    figure(title, &panels, 1)
}

fn legend_rows(p: &Panel, panel_w: f64) -> usize {
    let mut rows = 1;
    let mut x = 0.0;
    for ser in &p.series {
        let item = legend_width(&ser.name);
        if x > 0.0 && x + item > panel_w - LEFT - RIGHT {
            rows += 1;
            x = 0.0;
        }
        x += item;
    }
    rows
}

fn legend_width(name: &str) -> f64 {
    30.0 + 6.2 * name.chars().count() as f64
}

fn draw_panel(s: &mut String, p: &Panel, left: f64, top: f64, panel_w: f64) {
    let (x0, x1) = (left + LEFT, left + panel_w - RIGHT);
    let (y0, y1) = (top + TOP, top + PANEL_H - AXIS_BOTTOM);
    let _ = writeln!(s, r#"<g class="panel">"#);
    if !p.title.is_empty() {
        let _ = writeln!(s, r#"<text x="{x0}" y="{}" font-size="12" font-weight="bold">{}</text>"#, top + 16.0, escape(&p.title));
    }
    let _ = writeln!(s, r##"<rect x="{x0}" y="{y0}" width="{}" height="{}" fill="#fcfcfc" stroke="#888"/>"##, x1 - x0, y1 - y0);
    let ty = |y: f64| if p.log_y { if y > 0.0 { y.log10() } else { f64::NAN } } else { y };
    let finite: Vec<(f64, f64)> = p.series.iter().flat_map(|s| s.points.iter().map(|&(x, y)| (x, ty(y)))).filter(|q| q.0.is_finite() && q.1.is_finite()).collect();
    if finite.is_empty() {
        let _ = writeln!(s, r##"<text x="{}" y="{}" text-anchor="middle" fill="#888">no data</text></g>"##, (x0 + x1) / 2.0, (y0 + y1) / 2.0);
        return;
    }
    let (mut xmin, mut xmax) = finite.iter().fold((f64::MAX, f64::MIN), |(a, b), q| (a.min(q.0), b.max(q.0)));
    let (mut ymin, mut ymax) = finite.iter().fold((f64::MAX, f64::MIN), |(a, b), q| (a.min(q.1), b.max(q.1)));
    if let Some((lo, hi)) = p.y_range {
        (ymin, ymax) = (ty(lo), ty(hi));
    }
    if xmax <= xmin {
        (xmin, xmax) = (xmin - 0.5, xmax + 0.5);
    }
    if ymax <= ymin {
        let pad = if ymin == 0.0 { 1.0 } else { ymin.abs() * 0.1 };
        (ymin, ymax) = (ymin - pad, ymax + pad);
    }
    let xt = ticks(xmin, xmax, ((x1 - x0) / 90.0).max(2.0) as usize);
    (xmin, xmax) = (xmin.min(xt.first().copied().unwrap_or(xmin)), xmax.max(xt.last().copied().unwrap_or(xmax)));
    let yt = if p.log_y {
        (ymin, ymax) = (ymin.floor(), ymax.ceil().max(ymin.floor() + 1.0));
        Vec::new()
    } else if p.y_range.is_some() {
        // Round ticks over the given range; the area a little wider, so that points on its
        // bounds (a 0% or 100% rate) are not drawn on the frame.
        let t = ticks(ymin, ymax, 5);
        let pad = 0.03 * (ymax - ymin);
        (ymin, ymax) = (ymin - pad, ymax + pad);
        t
    } else {
        let t = ticks(ymin, ymax, 5);
        (ymin, ymax) = (ymin.min(t.first().copied().unwrap_or(ymin)), ymax.max(t.last().copied().unwrap_or(ymax)));
        t
    };
    let px = |x: f64| x0 + (x - xmin) / (xmax - xmin) * (x1 - x0);
    let py = |y: f64| y1 - (y - ymin) / (ymax - ymin) * (y1 - y0);
    // Grid lines and tick labels.
    let xstep = if xt.len() > 1 { xt[1] - xt[0] } else { 1.0 };
    for &x in xt.iter().filter(|&&x| x >= xmin - 1e-9 && x <= xmax + 1e-9) {
        let _ = writeln!(s, r##"<line x1="{0:.1}" x2="{0:.1}" y1="{y0}" y2="{y1}" stroke="#e4e4e4"/><line x1="{0:.1}" x2="{0:.1}" y1="{y1}" y2="{1}" stroke="#888"/><text x="{0:.1}" y="{2}" text-anchor="middle">{3}</text>"##, px(x), y1 + 4.0, y1 + 15.0, tick_label(x, xstep));
    }
    if p.log_y {
        let (d0, d1) = (ymin as i32, ymax as i32);
        for d in d0..=d1 {
            let y = py(f64::from(d));
            let _ = writeln!(s, r##"<line x1="{x0}" x2="{x1}" y1="{y:.1}" y2="{y:.1}" stroke="#d8d8d8"/><line x1="{}" x2="{x0}" y1="{y:.1}" y2="{y:.1}" stroke="#888"/><text x="{}" y="{:.1}" text-anchor="end">10<tspan dy="-5" font-size="8">{d}</tspan></text>"##, x0 - 5.0, x0 - 7.0, y + 4.0);
            if d < d1 {
                for m in 2..10 {
                    let ym = py(f64::from(d) + f64::from(m).log10());
                    let _ = writeln!(s, r##"<line x1="{}" x2="{x0}" y1="{ym:.1}" y2="{ym:.1}" stroke="#aaa"/>"##, x0 - 3.0);
                }
            }
        }
    } else {
        let ystep = if yt.len() > 1 { yt[1] - yt[0] } else { 1.0 };
        for &y in yt.iter().filter(|&&y| y >= ymin - 1e-9 && y <= ymax + 1e-9) {
            let _ = writeln!(s, r##"<line x1="{x0}" x2="{x1}" y1="{0:.1}" y2="{0:.1}" stroke="#e4e4e4"/><line x1="{1}" x2="{x0}" y1="{0:.1}" y2="{0:.1}" stroke="#888"/><text x="{2}" y="{3:.1}" text-anchor="end">{4}</text>"##, py(y), x0 - 5.0, x0 - 7.0, py(y) + 4.0, tick_label(y, ystep));
        }
    }
    let _ = writeln!(s, r#"<text x="{}" y="{}" text-anchor="middle">{}</text>"#, (x0 + x1) / 2.0, y1 + 30.0, escape(&p.x_label));
    if !p.y_label.is_empty() {
        let (cx, cy) = (left + 13.0, (y0 + y1) / 2.0);
        let _ = writeln!(s, r#"<text x="{cx}" y="{cy}" text-anchor="middle" transform="rotate(-90 {cx} {cy})">{}</text>"#, escape(&p.y_label));
    }
    // The data, clipped to the plot area.
    let clip = format!("c{:x}", (left * 7919.0 + top * 104_729.0) as u64);
    let _ = writeln!(s, r#"<clipPath id="{clip}"><rect x="{x0}" y="{y0}" width="{}" height="{}"/></clipPath><g clip-path="url(#{clip})">"#, x1 - x0, y1 - y0);
    for (si, ser) in p.series.iter().enumerate() {
        let c = COLOURS[si % COLOURS.len()];
        let pts: Vec<(f64, f64)> = ser.points.iter().map(|&(x, y)| (px(x), py(ty(y)))).filter(|q| q.0.is_finite() && q.1.is_finite()).collect();
        if pts.len() > 1 {
            let dash = if ser.dashed { r#" stroke-dasharray="5 3""# } else { "" };
            let path: Vec<String> = pts.iter().map(|(x, y)| format!("{x:.1},{y:.1}")).collect();
            let _ = writeln!(s, r#"<polyline fill="none" stroke="{c}" stroke-width="1.4"{dash} points="{}"/>"#, path.join(" "));
        }
        if ser.markers || pts.len() == 1 {
            for (x, y) in &pts {
                let _ = writeln!(s, r#"<circle cx="{x:.1}" cy="{y:.1}" r="2.8" fill="{c}"/>"#);
            }
        }
    }
    s.push_str("</g>\n");
    // The legend, under the axis label.
    let (mut lx, mut ly) = (x0, y1 + 50.0);
    for (si, ser) in p.series.iter().enumerate() {
        let item = legend_width(&ser.name);
        if lx > x0 && lx + item > x1 {
            lx = x0;
            ly += LEGEND_ROW;
        }
        let c = COLOURS[si % COLOURS.len()];
        let dash = if ser.dashed { r#" stroke-dasharray="5 3""# } else { "" };
        let _ = writeln!(s, r#"<line x1="{lx}" x2="{}" y1="{}" y2="{}" stroke="{c}" stroke-width="2"{dash}/><text x="{}" y="{ly}">{}</text>"#, lx + 22.0, ly - 4.0, ly - 4.0, lx + 26.0, escape(&ser.name));
        lx += item;
    }
    s.push_str("</g>\n");
}

/// Round tick values (1, 2, 2.5 or 5 times a power of ten) covering `[lo, hi]`, about `target`
/// of them.
pub fn ticks(lo: f64, hi: f64, target: usize) -> Vec<f64> {
    if !(lo.is_finite() && hi.is_finite()) || hi <= lo {
        return vec![lo];
    }
    let raw = (hi - lo) / target.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 2.5, 5.0, 10.0].iter().map(|m| m * mag).find(|&st| st >= raw).unwrap_or(10.0 * mag);
    let first = (lo / step).floor() as i64;
    let last = (hi / step).ceil() as i64;
    (first..=last).map(|i| i as f64 * step).collect()
}

/// A tick value written with the decimals its step needs; thousands as `k`, millions as `M`.
pub fn tick_label(v: f64, step: f64) -> String {
    if step < 1e-3 && v != 0.0 {
        // Small numbers in scientific notation, with the digits the step needs.
        let digits = ((v.abs().log10().floor() - step.log10().floor()).max(0.0) as usize).min(6);
        let t = format!("{v:.digits$e}");
        let (m, e) = t.split_once('e').unwrap_or((&t, "0"));
        let m = if m.contains('.') { m.trim_end_matches('0').trim_end_matches('.') } else { m };
        return format!("{m}e{e}");
    }
    let (v, step, suffix) = if step >= 1e6 {
        (v / 1e6, step / 1e6, "M")
    } else if step >= 1e3 {
        (v / 1e3, step / 1e3, "k")
    } else {
        (v, step, "")
    };
    let decimals = if step >= 1.0 && (step - step.round()).abs() < 1e-9 { 0 } else { (-(step.log10().floor()) as i32 + 1).clamp(0, 8) as usize };
    let mut t = format!("{v:.decimals$}");
    if t.contains('.') {
        t = t.trim_end_matches('0').trim_end_matches('.').to_string();
    }
    if t == "-0" {
        t = "0".into();
    }
    t + suffix
}

/// `t` with the characters markup gives a meaning to escaped (for SVG and HTML text and
/// attribute values).
pub fn escape(t: &str) -> String {
    t.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

/// The `loss` and `held_out_loss` rows of a `metrics.jsonl` by step (empty when unreadable).
pub fn loss_series(metrics: &Path) -> Vec<Series> {
    let (mut train, mut held) = (Vec::new(), Vec::new());
    let text = std::fs::read_to_string(metrics).unwrap_or_default();
    for v in text.lines().filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok()) {
        let Some(step) = v["step"].as_f64() else { continue };
        if let Some(l) = v["loss"].as_f64() {
            train.push((step, l));
        }
        if let Some(l) = v["held_out_loss"].as_f64() {
            held.push((step, l));
        }
    }
    vec![Series::line("train loss", train), Series { name: "held-out loss".into(), points: held, dashed: true, markers: true }]
}

/// Whether `points` has any, and every `y` is above zero (so a log axis can show them).
pub fn all_positive(points: &[(f64, f64)]) -> bool {
    !points.is_empty() && points.iter().all(|p| p.1 > 0.0)
}

/// The loss panel of a run from its train and held-out loss by step: a log axis where every
/// loss is positive.
pub fn loss_panel_of(train: Vec<(f64, f64)>, held: Vec<(f64, f64)>) -> Panel {
    let log = all_positive(&train) && (held.is_empty() || all_positive(&held));
    let series = vec![Series::line("train loss", train), Series { name: "held-out loss".into(), points: held, dashed: true, markers: true }];
    Panel { title: "training loss".into(), x_label: "training step".into(), y_label: if log { "loss (log scale)".into() } else { "loss".into() }, series, log_y: log, y_range: None }
}

/// The loss panel of a run's `metrics.jsonl` (see [`loss_panel_of`]).
pub fn loss_panel(metrics: &Path) -> Panel {
    let mut series = loss_series(metrics).into_iter();
    let (train, held) = (series.next().map(|s| s.points).unwrap_or_default(), series.next().map(|s| s.points).unwrap_or_default());
    loss_panel_of(train, held)
}

/// Draws `loss` and `held_out_loss` of a `metrics.jsonl` into `out` (best effort: a plot is
/// never worth failing a run for).
pub fn loss_plot(metrics: &Path, out: &Path) {
    let _ = mimic_core::fsutil::write_file(out, figure("training loss", &[loss_panel(metrics)], 1).as_bytes());
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_round_and_cover_the_range() {
        assert_eq!(ticks(0.0, 20000.0, 5), vec![0.0, 5000.0, 10000.0, 15000.0, 20000.0]);
        assert_eq!(ticks(0.1, 1.0, 4), vec![0.0, 0.25, 0.5, 0.75, 1.0]);
        let t = ticks(-0.31, 0.42, 5);
        assert!(t[0] <= -0.31 && *t.last().unwrap() >= 0.42, "{t:?}");
        assert!(t.windows(2).all(|w| ((w[1] - w[0]) - 0.2).abs() < 1e-12), "{t:?}");
    }

    #[test]
    fn tick_labels_use_the_decimals_of_their_step() {
        assert_eq!(tick_label(15000.0, 5000.0), "15k");
        assert_eq!(tick_label(2500.0, 2500.0), "2.5k");
        assert_eq!(tick_label(0.75, 0.25), "0.75");
        assert_eq!(tick_label(0.4, 0.2), "0.4");
        assert_eq!(tick_label(-0.0, 0.2), "0");
        assert_eq!(tick_label(300.0, 100.0), "300");
        assert_eq!(tick_label(1.05e-4, 5e-6), "1.05e-4");
        assert_eq!(tick_label(1e-4, 5e-6), "1e-4");
        assert_eq!(tick_label(0.0, 5e-6), "0");
    }

    #[test]
    fn a_log_axis_is_labelled_by_decades_and_the_legend_sits_under_the_plot() {
        let p = Panel { title: "t".into(), x_label: "step".into(), y_label: "loss".into(), series: vec![Series::line("train loss", vec![(0.0, 0.5), (100.0, 2e-4)])], log_y: true, y_range: None };
        let s = figure("f", &[p], 1);
        for d in -4..=0 {
            assert!(s.contains(&format!(r#"font-size="8">{d}</tspan>"#)), "decade {d} unlabelled");
        }
        assert!(!s.contains(r#"font-size="8">1</tspan>"#));
        // The legend's text is below the plot area's bottom edge.
        let bottom = 34.0 + PANEL_H - AXIS_BOTTOM + 30.0 + 10.0; // clear of the x axis label's baseline
        let legend_y: f64 = s.split(r#"y=""#).filter_map(|t| t.split('"').next()?.parse().ok()).fold(0.0, f64::max);
        assert!(legend_y > bottom, "legend at y {legend_y}, plot bottom {bottom}");
        assert!(s.contains(">train loss</text>"));
    }

    #[test]
    fn a_grid_puts_panels_side_by_side() {
        let p = |t: &str| Panel { title: t.into(), x_label: "step".into(), series: vec![Series::line("a", vec![(0.0, 1.0), (1.0, 2.0)])], ..Panel::default() };
        let s = figure("grid", &[p("a"), p("b"), p("c"), p("d")], 2);
        assert!(s.contains(r#"width="1200""#), "{}", &s[..200]);
        assert_eq!(s.matches(r#"<g class="panel">"#).count(), 4);
        // Two rows: the height holds two panel rows, not four.
        let h: f64 = s.split(r#"height=""#).nth(1).unwrap().split('"').next().unwrap().parse().unwrap();
        assert!(h < 3.0 * PANEL_H, "{h}");
    }
}
