//! Small SVG line charts a person can open: the loss curve of a run, predicted against
//! demonstrated actions.

use std::fmt::Write as _;
use std::path::Path;

/// One named series of `(x, y)` points.
#[derive(Debug, Clone)]
pub struct Series {
    /// Legend text.
    pub name: String,
    /// Points.
    pub points: Vec<(f64, f64)>,
    /// Dashed line.
    pub dashed: bool,
}

const COLOURS: [&str; 8] = ["#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf"];

/// Renders panels of series (one panel each, stacked) into an SVG document.
pub fn svg(title: &str, panels: &[(String, Vec<Series>)], log_y: bool) -> String {
    let (w, ph) = (720.0, 220.0);
    let h = 40.0 + ph * panels.len() as f64;
    let mut s = String::new();
    let _ = writeln!(s, r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" font-family="sans-serif" font-size="11">"#);
    let _ = writeln!(s, r#"<rect width="100%" height="100%" fill="white"/><text x="10" y="20" font-size="14">{}</text>"#, escape(title));
    for (pi, (label, series)) in panels.iter().enumerate() {
        let top = 35.0 + ph * pi as f64;
        let (x0, x1, y0, y1) = (60.0, w - 20.0, top + 10.0, top + ph - 30.0);
        let tf = |y: f64| if log_y { y.max(1e-12).log10() } else { y };
        let pts: Vec<(f64, f64)> = series.iter().flat_map(|s| s.points.iter().map(|&(x, y)| (x, tf(y)))).filter(|p| p.1.is_finite()).collect();
        if pts.is_empty() {
            continue;
        }
        let (mut xmin, mut xmax, mut ymin, mut ymax) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for &(x, y) in &pts {
            xmin = xmin.min(x);
            xmax = xmax.max(x);
            ymin = ymin.min(y);
            ymax = ymax.max(y);
        }
        if xmax <= xmin {
            xmax = xmin + 1.0;
        }
        if ymax <= ymin {
            ymax = ymin + 1.0;
        }
        let px = |x: f64| x0 + (x - xmin) / (xmax - xmin) * (x1 - x0);
        let py = |y: f64| y1 - (y - ymin) / (ymax - ymin) * (y1 - y0);
        let _ = writeln!(s, r##"<rect x="{x0}" y="{y0}" width="{}" height="{}" fill="none" stroke="#999"/>"##, x1 - x0, y1 - y0);
        let fmt_y = |y: f64| if log_y { format!("{:.3e}", 10f64.powf(y)) } else { format!("{y:.3}") };
        let _ = writeln!(s, r#"<text x="5" y="{}">{}</text><text x="5" y="{}">{}</text>"#, y0 + 8.0, fmt_y(ymax), y1, fmt_y(ymin));
        let _ = writeln!(s, r#"<text x="{x0}" y="{}">{xmin:.0}</text><text x="{}" y="{}" text-anchor="end">{xmax:.0}</text>"#, y1 + 14.0, x1, y1 + 14.0);
        let _ = writeln!(s, r#"<text x="{}" y="{}" text-anchor="middle">{}</text>"#, (x0 + x1) / 2.0, y1 + 14.0, escape(label));
        for (si, ser) in series.iter().enumerate() {
            let c = COLOURS[si % COLOURS.len()];
            let path: Vec<String> = ser.points.iter().map(|&(x, y)| (x, tf(y))).filter(|p| p.1.is_finite()).map(|(x, y)| format!("{:.1},{:.1}", px(x), py(y))).collect();
            let dash = if ser.dashed { r#" stroke-dasharray="4 3""# } else { "" };
            let _ = writeln!(s, r#"<polyline fill="none" stroke="{c}" stroke-width="1.3"{dash} points="{}"/>"#, path.join(" "));
            let _ = writeln!(s, r#"<text x="{}" y="{}" fill="{c}">{}</text>"#, x0 + 8.0 + 130.0 * si as f64, y0 + 12.0, escape(&ser.name));
        }
    }
    s.push_str("</svg>\n");
    s
}

fn escape(t: &str) -> String {
    t.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;")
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
    vec![Series { name: "train loss".into(), points: train, dashed: false }, Series { name: "held-out loss".into(), points: held, dashed: true }]
}

/// Draws `loss` and `held_out_loss` of a `metrics.jsonl` into `out` (best effort: a plot is
/// never worth failing a run for).
pub fn loss_plot(metrics: &Path, out: &Path) {
    let series = loss_series(metrics);
    let log = series.iter().flat_map(|s| &s.points).all(|p| p.1 > 0.0);
    let _ = mimic_core::fsutil::write_file(out, svg("training loss", &[("step".into(), series)], log).as_bytes());
}
