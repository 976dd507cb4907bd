//! `verify`: checks a LeRobot dataset against its own metadata before anything trains on it.
//!
//! Opening a dataset already checks the episode table against `info.json` (episode and frame
//! totals), every parquet file's schema, and every row's task index. On top of that the check
//! here looks at each episode's rows (episode and frame indices, timestamps on the fps grid), the
//! statistics' shapes against the features, and each episode's video: that its file opens, that
//! the container's declared duration covers the episode's frames, and that the file's packets
//! actually reach its last frame (a cut mp4 whose index was written first passes the first two).
//! With `decode`, every frame of every video file is decoded and each episode's timestamps must
//! have a decoded frame within the reader's tolerance.
//!
//! Problems are collected, not raised: one report names every one, each with its file.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::dataset::LeRobotDataset;
use crate::video::{DEFAULT_TOLERANCE_S, VideoReader};

/// One problem found, with the file it concerns.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Problem {
    /// The file (or folder) at fault.
    pub path: PathBuf,
    /// What is wrong with it.
    pub message: String,
}

impl std::fmt::Display for Problem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.path.display(), self.message)
    }
}

/// What a verification looked at and what it found.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VerifyReport {
    /// The dataset root.
    pub root: PathBuf,
    /// `codebase_version`, when `info.json` could be read.
    pub codebase_version: Option<String>,
    /// Episodes checked.
    pub episodes: usize,
    /// Rows checked.
    pub frames: usize,
    /// Video files checked.
    pub video_files: usize,
    /// Frames decoded (with `decode` only).
    pub decoded_frames: Option<usize>,
    /// Every problem found (empty: the dataset is sound).
    pub problems: Vec<Problem>,
}

impl VerifyReport {
    /// Whether no problem was found.
    pub fn ok(&self) -> bool {
        self.problems.is_empty()
    }
}

/// Checks the dataset at `root` (see the module docs); `decode` adds a full decode of every
/// video frame. A dataset that does not open is one problem: the error opening it.
pub fn verify(root: &Path, decode: bool) -> VerifyReport {
    match LeRobotDataset::open(root) {
        Ok(ds) => verify_dataset(&ds, decode),
        Err(e) => VerifyReport {
            root: root.to_path_buf(),
            codebase_version: None,
            episodes: 0,
            frames: 0,
            video_files: 0,
            decoded_frames: None,
            problems: vec![problem_of(root, &e)],
        },
    }
}

/// The checks of [`verify`] past opening, on a dataset already open (training checks the one
/// it reads instead of reading it twice).
pub fn verify_dataset(ds: &LeRobotDataset, decode: bool) -> VerifyReport {
    let mut report = VerifyReport {
        root: ds.root().to_path_buf(),
        codebase_version: Some(ds.info().version.as_str().to_string()),
        episodes: ds.episodes().len(),
        frames: ds.len(),
        video_files: 0,
        decoded_frames: None,
        problems: Vec::new(),
    };
    check_rows(ds, &mut report.problems);
    check_stats(ds, &mut report.problems);
    check_videos(ds, decode, &mut report);
    report
}

/// The problem an error describes: its path when it names one (the errors of this crate
/// begin with the file they concern).
fn problem_of(root: &Path, e: &crate::DataError) -> Problem {
    use crate::DataError as E;
    let path = match e {
        E::Io { path, .. }
        | E::Missing { path, .. }
        | E::Json { path, .. }
        | E::UnsupportedVersion { path, .. }
        | E::Parquet { path, .. }
        | E::Inconsistent { path, .. }
        | E::Video { path, .. } => path.clone(),
        _ => root.to_path_buf(),
    };
    let text = e.to_string();
    let prefix = format!("{}: ", path.display());
    let message = text.strip_prefix(&prefix).map(str::to_string).unwrap_or(text);
    Problem { path, message }
}

/// Each episode's rows: its own episode index, frame indices 0..length in order, and
/// timestamps on the fps grid (within the video reader's tolerance).
fn check_rows(ds: &LeRobotDataset, problems: &mut Vec<Problem>) {
    let f = ds.frames();
    let fps = f64::from(ds.info().fps);
    for e in ds.episodes() {
        let file = ds.root().join(&e.data_file);
        let mut bad: Vec<String> = Vec::new();
        for (i, r) in (e.from..e.to).enumerate() {
            if f.episode_index[r] != e.index as i64 {
                bad.push(format!("row {r} has episode_index {} inside episode {}'s rows", f.episode_index[r], e.index));
            } else if f.frame_index[r] != i as i64 {
                bad.push(format!("episode {} row {r}: frame_index {} where {i} belongs", e.index, f.frame_index[r]));
            } else if (f64::from(f.timestamp[r]) - i as f64 / fps).abs() > DEFAULT_TOLERANCE_S + 1e-6 {
                bad.push(format!("episode {} frame {i}: timestamp {} s, off the {fps} fps grid ({:.6} s)", e.index, f.timestamp[r], i as f64 / fps));
            }
            if bad.len() >= 3 {
                break;
            }
        }
        for message in bad {
            problems.push(Problem { path: file.clone(), message });
        }
    }
}

/// The statistics of every numeric feature have one value per element, and every camera's
/// per channel; a feature with no statistics is a problem only for state and action, which
/// training normalizes.
fn check_stats(ds: &LeRobotDataset, problems: &mut Vec<Problem>) {
    let path = ds.root().join("meta/stats.json");
    let Some(stats) = ds.stats() else {
        problems.push(Problem { path, message: "no statistics (neither meta/stats.json nor meta/episodes_stats.jsonl)".into() });
        return;
    };
    for feat in &ds.info().features {
        let want = if feat.dtype.is_visual() { 3 } else { feat.width() };
        match stats.features.get(&feat.key) {
            Some(s) => {
                for (name, v) in [("min", &s.min), ("max", &s.max), ("mean", &s.mean), ("std", &s.std)] {
                    if v.len() != want {
                        problems.push(Problem {
                            path: path.clone(),
                            message: format!("`{}`.{name} has {} values; the feature has {want} ({})", feat.key, v.len(), if feat.dtype.is_visual() { "channels" } else { "elements" }),
                        });
                    }
                }
            }
            None if feat.key == "action" || feat.key == "observation.state" => {
                problems.push(Problem { path: path.clone(), message: format!("no statistics for `{}`", feat.key) });
            }
            None => {}
        }
    }
}

/// The time in its file of each episode's frames: `from_timestamp` plus the row's timestamp.
fn check_videos(ds: &LeRobotDataset, decode: bool, report: &mut VerifyReport) {
    let f = ds.frames();
    // Per file: (episode, camera, the file times of its frames).
    let mut by_file: BTreeMap<PathBuf, Vec<(usize, String, Vec<f64>)>> = BTreeMap::new();
    for e in ds.episodes() {
        for cam in ds.info().cameras().filter(|c| c.dtype == crate::Dtype::Video) {
            let Some(span) = e.videos.get(&cam.key) else {
                report.problems.push(Problem {
                    path: ds.root().join(&e.data_file),
                    message: format!("episode {} has no video file for camera `{}`", e.index, cam.key),
                });
                continue;
            };
            let times = (e.from..e.to).map(|r| span.from_timestamp + f64::from(f.timestamp[r])).collect();
            by_file.entry(ds.root().join(&span.file)).or_default().push((e.index, cam.key.clone(), times));
        }
    }
    report.video_files = by_file.len();
    let tol = DEFAULT_TOLERANCE_S;
    let mut decoded_total = 0usize;
    for (path, eps) in &by_file {
        let opened = crate::dataset::inside_root(ds.root(), path.strip_prefix(ds.root()).unwrap_or(path))
            .and_then(|p| VideoReader::open(&p));
        let mut reader = match opened {
            Ok(r) => r,
            Err(e) => {
                report.problems.push(problem_of(path, &e));
                continue;
            }
        };
        let needed_end = eps.iter().filter_map(|(_, _, t)| t.last().copied()).fold(0.0f64, f64::max);
        // Container metadata first: the declared duration must cover the last frame's start.
        let before = report.problems.len();
        if let Some(d) = reader.declared_duration() {
            for (ep, cam, times) in eps {
                if let Some(&last) = times.last() {
                    if last > d + tol {
                        report.problems.push(Problem {
                            path: path.clone(),
                            message: format!("declares {d:.3} s of video; episode {ep} (`{cam}`) needs a frame at {last:.3} s"),
                        });
                    }
                }
            }
        }
        // Then the packets: seek to just before the last frame needed and read to the end (a file
        // already short by its own account needs no second report).
        let short = report.problems.len() > before;
        match reader.packets_reach(needed_end) {
            _ if short => {}
            Ok(Some(t)) if t + tol >= needed_end => {}
            Ok(reach) => {
                // Cut short: find where the data ends, reading from the start.
                let end = match reader.packets_reach(0.0) {
                    Ok(end) => end.or(reach),
                    Err(_) => reach,
                };
                let ends = end.map_or_else(|| "holds no video packets".to_string(), |t| format!("has video data only up to {t:.3} s"));
                for (ep, cam, times) in eps {
                    if let Some(&last) = times.last() {
                        if end.is_none_or(|t| t + tol < last) {
                            report.problems.push(Problem {
                                path: path.clone(),
                                message: format!("{ends}; episode {ep} (`{cam}`) needs frames up to {last:.3} s (the file looks truncated)"),
                            });
                        }
                    }
                }
            }
            Err(e) => report.problems.push(problem_of(path, &e)),
        }
        if decode {
            match reader.decode_all_times() {
                Ok(mut decoded) => {
                    decoded_total += decoded.len();
                    decoded.sort_by(f64::total_cmp);
                    for (ep, cam, times) in eps {
                        let missing: Vec<f64> = times.iter().copied().filter(|&t| !has_frame_near(&decoded, t, tol)).collect();
                        if let Some(first) = missing.first() {
                            report.problems.push(Problem {
                                path: path.clone(),
                                message: format!(
                                    "episode {ep} (`{cam}`): {} of its {} frames do not decode (the first at {first:.3} s)",
                                    missing.len(),
                                    times.len()
                                ),
                            });
                        }
                    }
                }
                Err(e) => report.problems.push(problem_of(path, &e)),
            }
        }
    }
    if decode {
        report.decoded_frames = Some(decoded_total);
    }
}

/// Whether sorted `times` holds one within `tol` of `t`.
fn has_frame_near(times: &[f64], t: f64, tol: f64) -> bool {
    let i = times.partition_point(|&x| x < t - tol);
    times.get(i).is_some_and(|&x| (x - t).abs() <= tol)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_lookup_takes_the_tolerance_both_ways() {
        let times = [0.0, 0.02, 0.04];
        assert!(has_frame_near(&times, 0.02, 1e-4));
        assert!(has_frame_near(&times, 0.02005, 1e-4));
        assert!(has_frame_near(&times, 0.03995, 1e-4));
        assert!(!has_frame_near(&times, 0.03, 1e-4));
        assert!(!has_frame_near(&times, 0.06, 1e-4));
        assert!(!has_frame_near(&[], 0.0, 1e-4));
    }
}
