//! `mimic report` checked in a real browser: a run's page and a page over three runs are
//! rendered by headless Chromium (Debian's `chromium`, which `scripts/bootstrap.sh` installs),
//! which must report no console or load errors; a screenshot must show ink in every plot area.
//! The checker itself is shown to catch a broken page.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn mimic(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_mimic")).args(args).env_remove("MIMIC_LOG").output().expect("the mimic binary runs")
}

fn ok(out: Output, what: &str) -> String {
    assert!(out.status.success(), "{what}: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// Put first in `<head>`: load and script errors are kept; after the load event the plot areas'
/// page rectangles and the page's height are written into `<pre id="layout">` for the dump.
const PROBE: &str = r#"<script>
window.__errors = [];
window.addEventListener('error', function (e) {
  var t = e.target;
  window.__errors.push(t && t !== window && t.tagName ? ('cannot load ' + t.tagName + ' ' + (t.currentSrc || t.src || '')) : ('script error: ' + e.message));
}, true);
var __ce = console.error; console.error = function () { window.__errors.push('console.error: ' + Array.prototype.join.call(arguments, ' ')); __ce.apply(console, arguments); };
window.addEventListener('load', function () {
  var areas = [];
  var add = function (el, kind) { var r = el.getBoundingClientRect(); areas.push({kind: kind, x: r.left + window.scrollX, y: r.top + window.scrollY, w: r.width, h: r.height}); };
  document.querySelectorAll('figure.plot svg g.panel > rect').forEach(function (el) { add(el, 'panel'); });
  document.querySelectorAll('figure.plot img').forEach(function (el) { add(el, 'img'); if (!el.complete || el.naturalWidth === 0) { window.__errors.push('image not decoded'); } });
  var pre = document.createElement('pre'); pre.id = 'layout';
  pre.textContent = JSON.stringify({height: document.documentElement.scrollHeight, areas: areas, errors: window.__errors});
  document.body.appendChild(pre);
});
</script>"#;

#[derive(Debug)]
struct Rendered {
    errors: Vec<String>,
    areas: Vec<serde_json::Value>,
    shot: mimic_data::RgbImage,
}

fn chromium(args: &[&str]) -> Output {
    let out = Command::new("chromium")
        .args(["--headless=new", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--force-device-scale-factor=1", "--no-first-run", "--disable-extensions", "--enable-logging=stderr", "--v=0"])
        .args(args)
        .output()
        .expect("chromium runs (scripts/bootstrap.sh installs Debian's chromium for these tests)");
    assert!(out.status.success(), "chromium failed: {}", String::from_utf8_lossy(&out.stderr));
    out
}

/// Renders `page` (a copy with the probe, in the same folder so relative files resolve).
fn render(page: &Path, tmp: &Path) -> Rendered {
    let html = std::fs::read_to_string(page).expect("page");
    let probed = page.with_file_name(".probed_report.html");
    std::fs::write(&probed, html.replacen("<head>", &format!("<head>{PROBE}"), 1)).expect("probe copy");
    let url = format!("file://{}", probed.canonicalize().expect("path").display());
    let dump = chromium(&["--virtual-time-budget=5000", "--dump-dom", &url]);
    let dom = String::from_utf8_lossy(&dump.stdout).into_owned();
    let stderr = String::from_utf8_lossy(&dump.stderr).into_owned();
    let layout = dom.split("<pre id=\"layout\">").nth(1).and_then(|t| t.split("</pre>").next()).unwrap_or_else(|| panic!("the probe did not run; stderr: {stderr}"));
    let layout: serde_json::Value = serde_json::from_str(&layout.replace("&amp;", "&").replace("&lt;", "<").replace("&gt;", ">").replace("&quot;", "\"")).expect("layout JSON");
    let mut errors: Vec<String> = layout["errors"].as_array().expect("errors").iter().map(|e| e.as_str().unwrap_or_default().to_string()).collect();
    // What Chromium itself logs from the page's console.
    errors.extend(stderr.lines().filter(|l| l.contains(":CONSOLE") || l.contains("Uncaught")).map(str::to_string));
    let height = layout["height"].as_f64().expect("height").ceil() as u32;
    let shot = tmp.join("shot.png");
    let _ = std::fs::remove_file(&shot);
    chromium(&[&format!("--window-size=1300,{}", height.max(200)), &format!("--screenshot={}", shot.display()), &url]);
    std::fs::remove_file(&probed).expect("remove the probe copy");
    let shot = mimic_data::RgbImage::from_png(&std::fs::read(&shot).expect("screenshot")).expect("PNG");
    Rendered { errors, areas: layout["areas"].as_array().expect("areas").clone(), shot }
}

/// Share of the area's pixels unlike its most common colour, and whether any is a colour
/// (not a grey: the series are coloured, the axes and grid grey).
fn ink(shot: &mimic_data::RgbImage, a: &serde_json::Value) -> (f64, bool) {
    let f = |k: &str| a[k].as_f64().expect("rect") as i64;
    let (x0, y0, w, h) = (f("x") + 2, f("y") + 2, f("w") - 4, f("h") - 4);
    assert!(w > 20 && h > 20, "a plot area of {w}x{h}: {a}");
    let mut counts = std::collections::HashMap::new();
    let mut colourful = false;
    let mut n = 0;
    for y in y0..y0 + h {
        for x in x0..x0 + w {
            if x < 0 || y < 0 || x as u32 >= shot.width || y as u32 >= shot.height {
                continue;
            }
            let i = 3 * (y as usize * shot.width as usize + x as usize);
            let p = [shot.pixels[i], shot.pixels[i + 1], shot.pixels[i + 2]];
            let (mx, mn) = (*p.iter().max().unwrap_or(&0), *p.iter().min().unwrap_or(&0));
            colourful |= mx - mn > 60;
            *counts.entry(p).or_insert(0usize) += 1;
            n += 1;
        }
    }
    assert!(n > 0, "plot area outside the screenshot: {a}");
    let background = counts.values().max().copied().unwrap_or(0);
    ((n - background) as f64 / n as f64, colourful)
}

fn assert_renders_clean(page: &Path, tmp: &Path, min_areas: usize) -> Rendered {
    let r = render(page, tmp);
    assert!(r.errors.is_empty(), "{}: the browser reported {:?}", page.display(), r.errors);
    assert!(r.areas.len() >= min_areas, "{}: {} plot areas, expected at least {min_areas}", page.display(), r.areas.len());
    for a in &r.areas {
        let (share, colourful) = ink(&r.shot, a);
        assert!(share > 0.005 && colourful, "{}: a blank plot area {a} ({:.2}% ink, coloured: {colourful})", page.display(), 100.0 * share);
    }
    r
}

fn self_contained(html: &str) {
    for bad in ["<script", "<link", "@import", "https://", "src=\"http", "href=\"http"] {
        assert!(!html.contains(bad), "the page holds `{bad}`");
    }
    let http: Vec<&str> = html.match_indices("http://").map(|(i, _)| &html[i..(i + 30).min(html.len())]).filter(|t| !t.starts_with("http://www.w3.org/2000/svg")).collect();
    assert!(http.is_empty(), "network addresses in the page: {http:?}");
}

#[test]
fn reports_of_one_run_and_of_three_render_cleanly_in_chromium() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let data = tmp.path().join("particle");
    let d = data.to_str().expect("utf-8");
    ok(mimic(&["record", "--task", "particle", "--dims", "2", "--episodes", "12", "--out", d]), "record");
    let runs = tmp.path().join("runs");
    for seed in 0..3 {
        let cfg = tmp.path().join(format!("bc{seed}.toml"));
        std::fs::write(
            &cfg,
            format!(
                "[run]\nname = \"bc_seed{seed}\"\nseed = {seed}\noutput_dir = \"{}\"\n[dataset]\npath = \"{d}\"\nheld_out_episodes = [10, 11]\n[policy]\ntype = \"bc\"\nhidden = [32]\n[train]\nsteps = 600\nbatch_size = 32\nlog_every = 20\ncheckpoint_every = 150\neval_every = 150\nkeep_last = 10\n",
                runs.display()
            ),
        )
        .expect("config");
        let out = ok(mimic(&["train", cfg.to_str().expect("utf-8")]), "train");
        let _ = out;
        let run = runs.join(format!("bc_seed{seed}"));
        assert!(run.join("report.html").is_file(), "train wrote the run's page");
        let r = run.to_str().expect("utf-8");
        ok(mimic(&["eval", "sim", "--task", "particle", "--dims", "2", "--episodes", "4", "--checkpoint", r, "--all-checkpoints"]), "eval all");
        ok(mimic(&["eval", "sim", "--task", "particle", "--dims", "2", "--episodes", "6", "--checkpoint", r]), "eval");
        ok(mimic(&["eval", "offline", "--checkpoint", r]), "eval offline");
    }
    let run = runs.join("bc_seed0");
    // A video the run's evaluation recorded elsewhere is copied beside the page.
    let video = tmp.path().join("elsewhere.mp4");
    std::fs::copy(repo_root().join("tests/fixtures/lerobot/tiny_v30_a/videos/observation.images.top/chunk-000/file-000.mp4"), &video).expect("video");
    let eval_json = run.join("eval_sim.json");
    let mut ev: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&eval_json).expect("eval_sim.json kept in the run")).expect("JSON");
    assert_eq!((ev["episodes"].as_u64(), ev["task"].as_str()), (Some(6), Some("particle_2d")), "{ev}");
    ev["video"] = serde_json::json!(video.canonicalize().expect("path"));
    std::fs::write(&eval_json, ev.to_string()).expect("write");

    let out = ok(mimic(&["report", run.to_str().expect("utf-8")]), "report");
    let page = run.join("report.html");
    assert!(out.contains(&page.display().to_string()) && out.contains("eval_video.mp4"), "{out}");
    assert_eq!(std::fs::read(run.join("eval_video.mp4")).expect("copied"), std::fs::read(&video).expect("video"));
    let html = std::fs::read_to_string(&page).expect("page");
    self_contained(&html);
    for part in ["training curves", "closed-loop success by checkpoint", "Closed-loop evaluations", "Offline evaluation", "Config", "<video", "steps = 600"] {
        assert!(html.contains(part), "the run's page lacks `{part}`");
    }
    // loss, success curve, learning rate, gradient norm, throughput; offline errors; the grid.
    let one = assert_renders_clean(&page, tmp.path(), 7);
    assert!(one.areas.iter().any(|a| a["kind"] == "img"), "the offline grid is on the page");

    let names: Vec<String> = (0..3).map(|s| runs.join(format!("bc_seed{s}")).display().to_string()).collect();
    let args: Vec<&str> = std::iter::once("report").chain(names.iter().map(String::as_str)).collect();
    let out = ok(mimic(&args), "report of three");
    let page = runs.join("report.html");
    assert!(out.contains(&page.display().to_string()) && out.contains("3 runs"), "{out}");
    let html = std::fs::read_to_string(&page).expect("page");
    self_contained(&html);
    for s in 0..3 {
        assert!(html.contains(&format!("href=\"bc_seed{s}/report.html\"")), "a link to run {s}'s page");
        assert!(html.contains(&format!(">bc_seed{s} success rate</text>")), "run {s}'s success curve in the overlay's legend");
    }
    // Train loss, held-out loss, success, throughput.
    assert_renders_clean(&page, tmp.path(), 4);
}

#[test]
fn the_browser_check_catches_a_broken_page_and_a_blank_plot() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let page = tmp.path().join("broken.html");
    let blank = r##"<svg width="300" height="200"><g class="panel"><rect x="10" y="10" width="280" height="180" fill="#fcfcfc"/></g></svg>"##;
    std::fs::write(&page, format!("<!DOCTYPE html><html><head></head><body><figure class=\"plot\">{blank}</figure><img src=\"missing.png\"><script>console.error('boom')</script></body></html>")).expect("page");
    let r = render(&page, tmp.path());
    assert!(r.errors.iter().any(|e| e.contains("missing.png")), "a missing file is caught: {:?}", r.errors);
    assert!(r.errors.iter().any(|e| e.contains("boom")), "a console error is caught: {:?}", r.errors);
    assert_eq!(r.areas.len(), 1);
    let (share, colourful) = ink(&r.shot, &r.areas[0]);
    assert!(share < 0.005 && !colourful, "an empty plot area reads as blank ({share})");
}
