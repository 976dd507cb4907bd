//! `mimic report`: one self-contained HTML page per run (inline SVG, no scripts, no network),
//! or one page laying several runs over each other (the seeds of a results row, say).
//!
//! A run's page holds its config, the loss and held-out curves and the other logged numbers,
//! the success-against-step curve where `eval sim --all-checkpoints` made one, every closed-loop
//! evaluation of its checkpoints, the offline evaluation's grid, the evaluation video (a file
//! beside the page) and the run's timings. `train`, `eval sim` and `eval offline` refresh it
//! when they end.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::bail;
use serde::{Deserialize, Serialize};
use serde_json::Value;

use mimic_policies::plot::{Panel, Series, all_positive, escape, figure, loss_panel_of};

/// What to report on.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReportSpec {
    /// Run folders (one: its own page; several: one page over all of them).
    pub runs: Vec<PathBuf>,
    /// The page to write (default: `RUN/report.html` for one run; `report.html` in the runs'
    /// common parent folder for several).
    pub out: Option<PathBuf>,
}

/// What was written.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ReportOut {
    /// The page.
    pub path: PathBuf,
    /// Runs on it.
    pub runs: usize,
    /// Plots on it.
    pub plots: usize,
    /// Files the page shows that sit beside it (the evaluation video).
    pub beside: Vec<PathBuf>,
}

/// The numbers `metrics.jsonl` rows hold that are not losses to draw with the loss.
const NOT_LOSS_PARTS: [&str; 8] = ["step", "loss", "lr", "grad_norm", "steps_per_s", "samples_per_s", "elapsed_s", "held_out_loss"];

/// What a run folder holds, read leniently (a killed run's half line is skipped).
#[derive(Debug, Default)]
struct Run {
    dir: PathBuf,
    name: String,
    config: Option<String>,
    config_value: Option<toml::Value>,
    summary: Option<Value>,
    /// A primitive's fit (`metrics.json`).
    fit: Option<Value>,
    metrics: Vec<Value>,
    curve: Option<Value>,
    /// `(where, eval_sim.json)` for the run and each of its checkpoints.
    evals: Vec<(String, Value)>,
    /// `(where, offline_eval.json, offline_eval.svg)`.
    offline: Vec<(String, Value, Option<PathBuf>)>,
}

fn read_json(path: &Path) -> Option<Value> {
    serde_json::from_str(&std::fs::read_to_string(path).ok()?).ok()
}

impl Run {
    fn load(dir: &Path) -> anyhow::Result<Self> {
        if !dir.is_dir() {
            bail!("{}: no such run folder", dir.display());
        }
        let has = |f: &str| dir.join(f).is_file();
        if !has("config.toml") && !has("metrics.jsonl") {
            bail!("{}: not a run folder (it has neither config.toml nor metrics.jsonl; give the folder `mimic train` wrote)", dir.display());
        }
        let name = dir.canonicalize().ok().and_then(|d| d.file_name().map(|n| n.to_string_lossy().into_owned())).unwrap_or_else(|| dir.display().to_string());
        let config = std::fs::read_to_string(dir.join("config.toml")).ok();
        let config_value = config.as_deref().and_then(|c| toml::from_str::<toml::Value>(c).ok());
        let metrics = std::fs::read_to_string(dir.join("metrics.jsonl")).unwrap_or_default().lines().filter_map(|l| serde_json::from_str::<Value>(l).ok()).filter(|v| v["step"].is_u64()).collect();
        let mut places = vec![(String::from("run"), dir.to_path_buf()), ("best/".into(), dir.join("best"))];
        places.extend(mimic_policies::trainer::step_checkpoints(dir).into_iter().map(|c| (format!("checkpoints/{}", c.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default()), c)));
        let mut evals = Vec::new();
        let mut offline = Vec::new();
        for (label, place) in &places {
            if let Some(v) = read_json(&place.join("eval_sim.json")) {
                evals.push((label.clone(), v));
            }
            if let Some(v) = read_json(&place.join("offline_eval.json")) {
                let svg = place.join("offline_eval.svg");
                offline.push((label.clone(), v, svg.is_file().then_some(svg)));
            }
        }
        Ok(Self { dir: dir.to_path_buf(), name, config, config_value, summary: read_json(&dir.join("train_summary.json")), fit: read_json(&dir.join("metrics.json")), metrics, curve: read_json(&dir.join("success_curve.json")), evals, offline })
    }

    fn config_str(&self, table: &str, key: &str) -> Option<String> {
        let v = self.config_value.as_ref()?.get(table)?.get(key)?;
        Some(v.as_str().map_or_else(|| v.to_string(), str::to_string))
    }

    fn series(&self, key: &str) -> Vec<(f64, f64)> {
        self.metrics.iter().filter_map(|r| Some((r["step"].as_f64()?, r.get(key)?.as_f64()?))).collect()
    }

    fn loss_parts(&self) -> Vec<String> {
        let mut keys: Vec<String> = Vec::new();
        for r in &self.metrics {
            for (k, v) in r.as_object().into_iter().flatten() {
                if v.is_number() && !NOT_LOSS_PARTS.contains(&k.as_str()) && !keys.contains(k) {
                    keys.push(k.clone());
                }
            }
        }
        keys
    }

    fn curve_rows(&self) -> Vec<Value> {
        self.curve.as_ref().and_then(|c| c["checkpoints"].as_array().cloned()).unwrap_or_default()
    }

    /// The evaluation with the most episodes, the latest first among equals (`best/`, then the
    /// run's own).
    fn headline_eval(&self) -> Option<&(String, Value)> {
        self.evals.iter().max_by_key(|(w, v)| (v["episodes"].as_u64().unwrap_or(0), u8::from(w == "best/") + 2 * u8::from(w == "run")))
    }
}

fn panel(title: &str, y_label: &str, series: Vec<Series>, log_y: bool) -> Panel {
    Panel { title: title.into(), x_label: "training step".into(), y_label: y_label.into(), series, log_y, y_range: None }
}

/// The plots of one run.
fn run_panels(run: &Run) -> Vec<Panel> {
    let mut out = Vec::new();
    out.push(loss_panel_of(run.series("loss"), run.series("held_out_loss")));
    let parts = run.loss_parts();
    if !parts.is_empty() {
        let series: Vec<Series> = parts.iter().map(|k| Series::line(k.clone(), run.series(k))).collect();
        let log = series.iter().all(|s| all_positive(&s.points));
        out.push(panel("parts of the loss", if log { "value (log scale)" } else { "value" }, series, log));
    }
    let rows = run.curve_rows();
    if !rows.is_empty() {
        out.push(crate::eval_sim::success_panel(&rows, ""));
    }
    out.push(panel("learning rate", "learning rate", vec![Series::line("lr", run.series("lr"))], false));
    let grad = run.series("grad_norm");
    let log = all_positive(&grad);
    out.push(panel("gradient norm (before clipping)", if log { "L2 norm (log scale)" } else { "L2 norm" }, vec![Series::line("grad_norm", grad)], log));
    out.push(panel("throughput", "training steps per second", vec![Series::line("steps/s", run.series("steps_per_s"))], false));
    out
}

/// The plots of several runs laid over each other, one colour per run.
fn overlay_panels(runs: &[Run]) -> Vec<Panel> {
    let each = |key: &str| runs.iter().map(|r| Series::line(r.name.clone(), r.series(key))).collect::<Vec<_>>();
    let mut out = Vec::new();
    for (title, key) in [("train loss", "loss"), ("held-out loss", "held_out_loss")] {
        let series = each(key);
        if series.iter().all(|s| s.points.is_empty()) {
            continue;
        }
        let log = series.iter().filter(|s| !s.points.is_empty()).all(|s| all_positive(&s.points));
        out.push(panel(title, if log { "loss (log scale)" } else { "loss" }, series, log));
    }
    if runs.iter().any(|r| !r.curve_rows().is_empty()) {
        let series = runs.iter().flat_map(|r| crate::eval_sim::success_series(&r.curve_rows(), &format!("{} ", r.name), false).into_iter().take(1)).collect();
        out.push(Panel { title: "closed-loop success by checkpoint".into(), x_label: "training step of the checkpoint".into(), y_label: "success rate (%)".into(), series, log_y: false, y_range: Some((0.0, 100.0)) });
    }
    out.push(panel("throughput", "training steps per second", each("steps_per_s"), false));
    out
}

fn pct(v: &Value) -> String {
    v.as_f64().map_or_else(|| "–".into(), |f| format!("{:.1}%", 100.0 * f))
}

fn num(v: &Value, digits: usize) -> String {
    v.as_f64().map_or_else(|| "–".into(), |f| if f != 0.0 && (f.abs() < 1e-3 || f.abs() >= 1e6) { format!("{f:.digits$e}") } else { format!("{f:.digits$}") })
}

fn base64(bytes: &[u8]) -> String {
    const A: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut s = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for c in bytes.chunks(3) {
        let n = (u32::from(c[0]) << 16) | (u32::from(*c.get(1).unwrap_or(&0)) << 8) | u32::from(*c.get(2).unwrap_or(&0));
        for (i, shift) in [18, 12, 6, 0].into_iter().enumerate() {
            s.push(if i <= c.len() { A[(n >> shift) as usize & 63] as char } else { '=' });
        }
    }
    s
}

const STYLE: &str = "body{font-family:sans-serif;margin:24px;max-width:1260px;color:#222}\
h1{font-size:22px}h2{font-size:17px;margin-top:28px;border-bottom:1px solid #ddd}\
table{border-collapse:collapse;font-size:13px}td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}\
th{background:#f3f3f3}td:first-child,th:first-child{text-align:left}\
pre{background:#f7f7f7;padding:10px;font-size:12px;overflow:auto;max-height:420px}\
figure.plot{margin:8px 0}figure.plot img{max-width:100%}.muted{color:#777}";

fn page_head(s: &mut String, title: &str) {
    let _ = write!(s, "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{}</title><style>{STYLE}</style></head><body>\n<h1>{}</h1>\n", escape(title), escape(title));
}

fn plot(s: &mut String, svg: &str, plots: &mut usize) {
    let _ = writeln!(s, "<figure class=\"plot\">{svg}</figure>");
    *plots += 1;
}

fn summary_row(s: &mut String, r: &Run, link: Option<&str>) {
    let sm = r.summary.clone().unwrap_or(Value::Null);
    let rows = r.curve_rows();
    let success = match r.headline_eval() {
        Some((w, v)) => format!("{} ({}, {} episodes)", pct(&v["success_rate"]), escape(w), v["episodes"]),
        // The every-checkpoint curve's `best/` (or its last checkpoint).
        None => rows.iter().rev().find(|c| c["best"] == true).or_else(|| rows.last()).map_or_else(|| "–".into(), |c| format!("{} ({}, {} episodes)", pct(&c["success_rate"]), escape(c["checkpoint"].as_str().unwrap_or("?")), c["episodes"])),
    };
    let name = link.map_or_else(|| escape(&r.name), |l| format!("<a href=\"{}\">{}</a>", escape(l), escape(&r.name)));
    let _ = writeln!(
        s,
        "<tr><td>{name}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{success}</td></tr>",
        escape(&r.config_str("policy", "type").unwrap_or_else(|| "–".into())),
        sm["steps"].as_u64().map_or_else(|| r.metrics.last().map_or("–".into(), |m| m["step"].to_string()), |v| v.to_string()),
        num(&sm["seconds"], 1),
        num(&sm["steps_per_second"], 1),
        num(&sm["last_loss"], 3),
        num(&sm["best_held_out_loss"], 3),
    );
}

const SUMMARY_HEAD: &str = "<table><tr><th>run</th><th>policy</th><th>steps</th><th>training s</th><th>steps/s</th><th>last loss</th><th>best held-out loss</th><th>closed-loop success</th></tr>";

fn eval_table(s: &mut String, run: &Run) {
    if run.evals.is_empty() {
        return;
    }
    s.push_str("<h2>Closed-loop evaluations</h2>\n<table><tr><th>checkpoint</th><th>task</th><th>episodes</th><th>success</th><th>95% interval</th><th>reward &ge;1</th><th>&ge;2</th><th>&ge;3</th><th>4</th><th>errors</th><th>seconds</th></tr>\n");
    for (w, v) in &run.evals {
        let ci = &v["success_ci95"];
        let st = &v["reached_stage"];
        let _ = writeln!(
            s,
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}–{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
            escape(w),
            escape(v["task"].as_str().unwrap_or("–")),
            v["episodes"],
            pct(&v["success_rate"]),
            pct(&ci[0]),
            pct(&ci[1]),
            pct(&st[0]),
            pct(&st[1]),
            pct(&st[2]),
            pct(&st[3]),
            v["errors"],
            num(&v["seconds"], 1)
        );
    }
    s.push_str("</table>\n");
}

/// The video of the run's headline evaluation, copied beside the page when it lies elsewhere;
/// its name relative to the page.
fn video_beside(run: &Run, page_dir: &Path) -> Option<(String, PathBuf)> {
    let v = run.evals.iter().rev().find_map(|(_, e)| e["video"].as_str().map(PathBuf::from).filter(|p| p.is_file()))?;
    let canon_dir = page_dir.canonicalize().ok()?;
    let canon = v.canonicalize().ok()?;
    if let Ok(rel) = canon.strip_prefix(&canon_dir) {
        return Some((rel.to_string_lossy().into_owned(), canon));
    }
    let dest = page_dir.join("eval_video.mp4");
    let fresh = std::fs::metadata(&dest).and_then(|d| Ok((d.len(), d.modified()?))).ok() == std::fs::metadata(&canon).and_then(|d| Ok((d.len(), d.modified()?))).ok();
    if !fresh {
        let tmp = page_dir.join(".eval_video.mp4.tmp");
        std::fs::copy(&canon, &tmp).and_then(|_| std::fs::rename(&tmp, &dest)).ok()?;
    }
    Some(("eval_video.mp4".into(), dest))
}

fn single_page(run: &Run, page_dir: &Path) -> (String, usize, Vec<PathBuf>) {
    let mut s = String::new();
    let mut plots = 0;
    let mut beside = Vec::new();
    page_head(&mut s, &format!("mimic run {}", run.name));
    let _ = writeln!(s, "<p class=\"muted\">{} · policy {} · dataset {}</p>", escape(&run.dir.display().to_string()), escape(&run.config_str("policy", "type").unwrap_or_else(|| "?".into())), escape(&run.config_str("dataset", "path").unwrap_or_else(|| "?".into())));
    s.push_str("<h2>Summary and timings</h2>\n");
    s.push_str(SUMMARY_HEAD);
    summary_row(&mut s, run, None);
    s.push_str("</table>\n");
    if let Some(fit) = &run.fit {
        s.push_str("<h2>Fit</h2>\n<table>");
        for (k, v) in fit.as_object().into_iter().flatten() {
            let _ = write!(s, "<tr><td>{}</td><td>{}</td></tr>", escape(k), escape(&v.to_string()));
        }
        s.push_str("</table>\n");
    }
    if !run.metrics.is_empty() {
        s.push_str("<h2>Training</h2>\n");
        plot(&mut s, &figure("training curves", &run_panels(run), 2), &mut plots);
    }
    eval_table(&mut s, run);
    if let Some((src, path)) = video_beside(run, page_dir) {
        let _ = writeln!(s, "<h2>Evaluation video</h2>\n<video controls width=\"480\" src=\"{}\"></video>\n<p class=\"muted\">{}</p>", escape(&src), escape(&src));
        beside.push(path);
    }
    for (w, v, svg) in &run.offline {
        let _ = writeln!(s, "<h2>Offline evaluation ({})</h2>\n<p>{} held-out frames: action MSE {}, L1 {}{}</p>", escape(w), v["frames"], num(&v["mse"], 3), num(&v["l1"], 3), v["gripper_l1"].as_f64().map_or(String::new(), |g| format!(", gripper L1 {g:.4}")));
        let by_h: Vec<(f64, f64)> = v["mse_by_horizon"].as_array().into_iter().flatten().enumerate().filter_map(|(i, m)| Some((i as f64, m.as_f64()?))).collect();
        let joints: Vec<(f64, f64)> = v["per_joint_mse"].as_array().into_iter().flatten().enumerate().filter_map(|(i, m)| Some((i as f64, m.as_f64()?))).collect();
        let mut panels = vec![Panel { title: "MSE per joint".into(), x_label: "action dimension".into(), y_label: "MSE (log scale)".into(), log_y: all_positive(&joints), series: vec![Series::dotted("MSE", joints)], y_range: None }];
        if by_h.len() > 1 {
            panels.push(Panel { title: "MSE along the chunk".into(), x_label: "steps ahead".into(), y_label: "MSE (log scale)".into(), log_y: all_positive(&by_h), series: vec![Series::line("MSE", by_h)], y_range: None });
        }
        plot(&mut s, &figure("offline errors", &panels, 2), &mut plots);
        if let Some(bytes) = svg.as_ref().and_then(|p| std::fs::read(p).ok()) {
            let _ = writeln!(s, "<figure class=\"plot\"><img alt=\"predicted against demonstrated actions\" src=\"data:image/svg+xml;base64,{}\"></figure>", base64(&bytes));
            plots += 1;
        }
    }
    if let Some(c) = &run.config {
        let _ = writeln!(s, "<h2>Config</h2>\n<pre>{}</pre>", escape(c));
    }
    s.push_str("</body></html>\n");
    (s, plots, beside)
}

fn overlay_page(runs: &[Run], page_dir: &Path) -> (String, usize) {
    let mut s = String::new();
    let mut plots = 0;
    page_head(&mut s, &format!("mimic: {} runs", runs.len()));
    s.push_str("<h2>Runs</h2>\n");
    s.push_str(SUMMARY_HEAD);
    let canon_dir = page_dir.canonicalize().ok();
    for r in runs {
        let page = r.dir.join("report.html");
        let link = canon_dir.as_ref().and_then(|d| page.canonicalize().ok()?.strip_prefix(d).ok().map(|p| p.to_string_lossy().into_owned()));
        summary_row(&mut s, r, link.as_deref());
    }
    s.push_str("</table>\n<h2>Curves</h2>\n");
    plot(&mut s, &figure("the runs laid over each other", &overlay_panels(runs), 2), &mut plots);
    for r in runs {
        if let Some(c) = &r.config {
            let _ = writeln!(s, "<details><summary>config of {}</summary><pre>{}</pre></details>", escape(&r.name), escape(c));
        }
    }
    s.push_str("</body></html>\n");
    (s, plots)
}

/// The common parent folder of `dirs` (`.` when there is none).
fn common_parent(dirs: &[PathBuf]) -> PathBuf {
    let canon: Vec<PathBuf> = dirs.iter().filter_map(|d| d.canonicalize().ok()).collect();
    let Some(first) = canon.first() else { return PathBuf::from(".") };
    let mut base = first.parent().map(Path::to_path_buf).unwrap_or_default();
    while !canon.iter().all(|d| d.starts_with(&base) && d != &base) {
        match base.parent() {
            Some(p) => base = p.to_path_buf(),
            None => return PathBuf::from("."),
        }
    }
    base
}

/// Writes the page for `spec.runs`.
pub fn report(spec: &ReportSpec) -> anyhow::Result<ReportOut> {
    if spec.runs.is_empty() {
        bail!("give at least one run folder");
    }
    let runs = spec.runs.iter().map(|d| Run::load(d)).collect::<anyhow::Result<Vec<_>>>()?;
    let out = match &spec.out {
        Some(o) => o.clone(),
        None if runs.len() == 1 => runs[0].dir.join("report.html"),
        None => common_parent(&spec.runs).join("report.html"),
    };
    let page_dir = out.parent().filter(|p| !p.as_os_str().is_empty()).map_or_else(|| PathBuf::from("."), Path::to_path_buf);
    if !page_dir.is_dir() {
        bail!("{}: no such folder for the report", page_dir.display());
    }
    let (html, plots, beside) = if runs.len() == 1 {
        single_page(&runs[0], &page_dir)
    } else {
        let (h, p) = overlay_page(&runs, &page_dir);
        (h, p, Vec::new())
    };
    mimic_core::fsutil::write_file(&out, html.as_bytes()).map_err(|e| anyhow::anyhow!("cannot write {}: {}", out.display(), mimic_core::text::io_reason(&e)))?;
    Ok(ReportOut { path: out, runs: runs.len(), plots, beside })
}

/// The run folder a checkpoint folder belongs to: the folder itself, the run of its `best/`,
/// or of its `checkpoints/step_*/` (`None` when it is no run's).
pub fn run_of(checkpoint: &Path) -> Option<PathBuf> {
    let is_run = |d: &Path| d.join("config.toml").is_file();
    let parent = checkpoint.parent().filter(|p| !p.as_os_str().is_empty());
    if let Some(parent) = parent {
        if checkpoint.file_name().is_some_and(|n| n == "best") && is_run(parent) {
            return Some(parent.to_path_buf());
        }
        if let Some(run) = parent.parent().filter(|p| !p.as_os_str().is_empty()) {
            if parent.file_name().is_some_and(|n| n == "checkpoints") && is_run(run) {
                return Some(run.to_path_buf());
            }
        }
    }
    is_run(checkpoint).then(|| checkpoint.to_path_buf())
}

/// Rewrites the run's page at the end of a job that added to the run (best effort: a report
/// page never fails the job it follows; a failure is a warning).
pub fn refresh(checkpoint: &Path) -> Option<PathBuf> {
    let run = run_of(checkpoint)?;
    match report(&ReportSpec { runs: vec![run], out: None }) {
        Ok(r) => Some(r.path),
        Err(e) => {
            tracing::warn!("the run's report page was not refreshed: {e:#}");
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base64_matches_the_standard_alphabet_and_padding() {
        assert_eq!(base64(b""), "");
        assert_eq!(base64(b"f"), "Zg==");
        assert_eq!(base64(b"fo"), "Zm8=");
        assert_eq!(base64(b"foo"), "Zm9v");
        assert_eq!(base64(b"foobar"), "Zm9vYmFy");
        assert_eq!(base64(&[0xff, 0xfe]), "//4=");
    }

    #[test]
    fn a_folder_that_is_not_a_run_is_refused_by_name() {
        let d = tempfile::tempdir().unwrap();
        let e = report(&ReportSpec { runs: vec![d.path().to_path_buf()], out: None }).unwrap_err().to_string();
        assert!(e.contains("not a run folder") && e.contains(&d.path().display().to_string()), "{e}");
        let e = report(&ReportSpec { runs: vec![d.path().join("nope")], out: None }).unwrap_err().to_string();
        assert!(e.contains("no such run folder"), "{e}");
        assert!(!d.path().join("report.html").exists());
    }

    #[test]
    fn the_common_parent_of_sibling_runs_is_their_folder() {
        let d = tempfile::tempdir().unwrap();
        for n in ["a", "b", "c/d"] {
            std::fs::create_dir_all(d.path().join(n)).unwrap();
        }
        let base = d.path().canonicalize().unwrap();
        assert_eq!(common_parent(&[d.path().join("a"), d.path().join("b")]), base);
        assert_eq!(common_parent(&[d.path().join("a"), d.path().join("c/d")]), base);
        assert_eq!(common_parent(&[d.path().join("c/d")]), base.join("c"));
    }
}
