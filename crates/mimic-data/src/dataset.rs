//! A LeRobot dataset on disk (codebase v2.0, v2.1 or v3.0), with its low-dimensional columns in
//! memory and camera frames decoded on request.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::columns::read_columns;
use crate::error::{DataError, Result};
use crate::image::RgbImage;
use crate::meta::{fill_template, read_jsonl, relative_inside, CodebaseVersion, Dtype, Episode, Info, VideoSpan, MAX_ROWS};
use crate::stats::Stats;
use crate::video::{VideoReader, DEFAULT_TOLERANCE_S};

/// The per-frame columns of the whole dataset, in global row order.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameTable {
    /// `timestamp` of each row, seconds from its episode's start.
    pub timestamp: Vec<f32>,
    /// `frame_index` of each row.
    pub frame_index: Vec<i64>,
    /// `episode_index` of each row.
    pub episode_index: Vec<i64>,
    /// `task_index` of each row.
    pub task_index: Vec<i64>,
    /// Numeric features (state, action, done...) by key: `(width, row-major values)`.
    pub vectors: BTreeMap<String, (usize, Vec<f32>)>,
}

impl FrameTable {
    /// The `width` values of feature `key` at `row`.
    pub fn vector(&self, key: &str, row: usize) -> Option<&[f32]> {
        let (w, v) = self.vectors.get(key)?;
        v.get(row * w..(row + 1) * w)
    }
}

/// A dataset opened for reading.
#[derive(Debug)]
pub struct LeRobotDataset {
    root: PathBuf,
    info: Info,
    episodes: Vec<Episode>,
    tasks: Vec<String>,
    frames: FrameTable,
    stats: Option<Stats>,
    row_episode: Vec<u32>,
    /// Data files, and for each global row its (file, row within the file): where `image`
    /// features' PNG bytes are read from on request.
    data_files: Vec<PathBuf>,
    row_location: Vec<(u32, u32)>,
}

/// One frame as a model consumes it, with an action chunk.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// Global row.
    pub index: usize,
    /// Episode of the row.
    pub episode_index: usize,
    /// Frame within the episode.
    pub frame_index: usize,
    /// Seconds from the episode's start.
    pub timestamp: f32,
    /// The row's task string.
    pub task: String,
    /// Every numeric feature at this row except `action` (e.g. `observation.state`).
    pub observation: BTreeMap<String, Vec<f32>>,
    /// `action` at rows t..t+k-1, clamped inside the episode.
    pub action: Vec<Vec<f32>>,
    /// Which of the `action` rows were clamped (past the episode's end).
    pub action_is_pad: Vec<bool>,
    /// Camera frames at this row, by key.
    pub images: BTreeMap<String, RgbImage>,
}

impl LeRobotDataset {
    /// Opens the dataset whose `meta/info.json` is under `root`, reading every data file.
    pub fn open(root: &Path) -> Result<Self> {
        let info = Info::load(root)?;
        let (episodes, tasks) = match info.version {
            CodebaseVersion::V20 | CodebaseVersion::V21 => read_v2_tables(root, &info)?,
            CodebaseVersion::V30 => read_v3_tables(root, &info)?,
        };
        let info_path = root.join("meta/info.json");
        if episodes.len() != info.total_episodes {
            return Err(DataError::inconsistent(
                &info_path,
                format!("total_episodes is {}, the episode table lists {}", info.total_episodes, episodes.len()),
            ));
        }
        let (frames, data_files, row_location) = read_frames(root, &info, &episodes)?;
        let total = frames.timestamp.len();
        if total != info.total_frames {
            return Err(DataError::inconsistent(
                &info_path,
                format!("total_frames is {}, the data files hold {total} rows", info.total_frames),
            ));
        }
        let mut row_episode = vec![0u32; total];
        for (i, ep) in episodes.iter().enumerate() {
            for r in ep.from..ep.to {
                row_episode[r] = i as u32;
            }
        }
        for (i, t) in frames.task_index.iter().enumerate() {
            if *t < 0 || *t as usize >= tasks.len() {
                return Err(DataError::inconsistent(
                    root.join(&episodes[row_episode[i] as usize].data_file),
                    format!("row {i} has task_index {t}, but there are {} tasks", tasks.len()),
                ));
            }
        }
        let stats = Stats::load(root)?;
        Ok(Self {
            root: root.to_path_buf(),
            info,
            episodes,
            tasks,
            frames,
            stats,
            row_episode,
            data_files,
            row_location,
        })
    }

    /// The dataset root.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// `meta/info.json`.
    pub fn info(&self) -> &Info {
        &self.info
    }

    /// Episodes in index order.
    pub fn episodes(&self) -> &[Episode] {
        &self.episodes
    }

    /// Task strings by task index.
    pub fn tasks(&self) -> &[String] {
        &self.tasks
    }

    /// The per-frame columns.
    pub fn frames(&self) -> &FrameTable {
        &self.frames
    }

    /// `meta/stats.json`, when the dataset has one.
    pub fn stats(&self) -> Option<&Stats> {
        self.stats.as_ref()
    }

    /// Rows.
    pub fn len(&self) -> usize {
        self.frames.timestamp.len()
    }

    /// No rows?
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Position in [`Self::episodes`] of the episode holding `row`.
    pub fn episode_of(&self, row: usize) -> Option<&Episode> {
        self.row_episode.get(row).map(|&i| &self.episodes[i as usize])
    }

    /// Global rows of `row + 0..k` clamped into its episode, and which were clamped.
    pub fn chunk_rows(&self, row: usize, k: usize) -> Result<(Vec<usize>, Vec<bool>)> {
        let ep = self.episode_of(row).ok_or_else(|| self.out_of_range(row))?;
        let rows = (0..k).map(|d| (row + d).clamp(ep.from, ep.to - 1)).collect();
        let pad = (0..k).map(|d| row + d >= ep.to).collect();
        Ok((rows, pad))
    }

    fn out_of_range(&self, row: usize) -> DataError {
        DataError::OutOfRange(format!(
            "{}: index {row} is past the last frame ({} frames)",
            self.root.display(),
            self.len()
        ))
    }

    /// The frame at `row` with an action chunk of `k` steps; `decode_images` decodes the cameras.
    pub fn sample(&self, row: usize, k: usize, decode_images: bool) -> Result<Sample> {
        let ep = self.episode_of(row).ok_or_else(|| self.out_of_range(row))?;
        let (rows, action_is_pad) = self.chunk_rows(row, k.max(1))?;
        let mut observation = BTreeMap::new();
        for (key, (w, v)) in &self.frames.vectors {
            if key != "action" {
                observation.insert(key.clone(), v[row * w..(row + 1) * w].to_vec());
            }
        }
        let action = match self.frames.vectors.get("action") {
            Some((w, v)) => rows.iter().map(|&r| v[r * w..(r + 1) * w].to_vec()).collect(),
            None => Vec::new(),
        };
        let mut images = BTreeMap::new();
        if decode_images {
            for cam in self.info.cameras().map(|c| c.key.clone()).collect::<Vec<_>>() {
                let img = self.decode_frames(&cam, &[row])?.pop().ok_or_else(|| {
                    DataError::OutOfRange(format!("no frame decoded for {cam} at row {row}"))
                })?;
                images.insert(cam, img);
            }
        }
        Ok(Sample {
            index: row,
            episode_index: ep.index,
            frame_index: self.frames.frame_index[row] as usize,
            timestamp: self.frames.timestamp[row],
            task: self.tasks[self.frames.task_index[row] as usize].clone(),
            observation,
            action,
            action_is_pad,
            images,
        })
    }

    /// Decodes camera `camera` at the given rows (all from one episode decode in one pass).
    pub fn decode_frames(&self, camera: &str, rows: &[usize]) -> Result<Vec<RgbImage>> {
        self.decode_frames_with(camera, rows, None, &mut VideoCache::default())
    }

    /// As [`Self::decode_frames`], resized to `(width, height)` when given, reusing the open
    /// video files in `cache`.
    pub fn decode_frames_with(
        &self,
        camera: &str,
        rows: &[usize],
        size: Option<(u32, u32)>,
        cache: &mut VideoCache,
    ) -> Result<Vec<RgbImage>> {
        let feature = self.info.feature(camera).filter(|f| f.dtype.is_visual()).ok_or_else(|| {
            DataError::OutOfRange(format!(
                "{}: no camera `{camera}` (cameras: {})",
                self.root.display(),
                self.info.cameras().map(|c| c.key.as_str()).collect::<Vec<_>>().join(", ")
            ))
        })?;
        if feature.dtype == Dtype::Image {
            return rows.iter().map(|&r| self.decode_png(camera, r, size)).collect();
        }
        let mut out = Vec::with_capacity(rows.len());
        // Group consecutive requests by video file so each file is opened once.
        let mut i = 0;
        while i < rows.len() {
            let ep = self.episode_of(rows[i]).ok_or_else(|| self.out_of_range(rows[i]))?;
            let span = ep.videos.get(camera).ok_or_else(|| {
                DataError::inconsistent(
                    self.root.join("meta"),
                    format!("episode {} has no video entry for `{camera}`", ep.index),
                )
            })?;
            let mut j = i;
            let mut times = Vec::new();
            while j < rows.len() {
                let e = self.episode_of(rows[j]).ok_or_else(|| self.out_of_range(rows[j]))?;
                if e.videos.get(camera).map(|s| &s.file) != Some(&span.file) {
                    break;
                }
                let s = &e.videos[camera];
                times.push(s.from_timestamp + f64::from(self.frames.timestamp[rows[j]]));
                j += 1;
            }
            let reader = cache.get(&inside_root(&self.root, &span.file)?)?;
            let frames = reader.frames_at_size(&times, DEFAULT_TOLERANCE_S, size)?;
            let (h, w) = match size {
                Some((w, h)) => (h, w),
                None => (feature.shape[0] as u32, feature.shape[1] as u32),
            };
            if let Some(f) = frames.iter().find(|f| f.height != h || f.width != w) {
                return Err(DataError::inconsistent(
                    self.root.join(&span.file),
                    format!("frames are {}x{}, info.json says {camera} is {w}x{h}", f.width, f.height),
                ));
            }
            out.extend(frames);
            i = j;
        }
        Ok(out)
    }
}

/// Open video files, reused across decodes (a handful, least recently used dropped first).
#[derive(Debug, Default)]
pub struct VideoCache {
    open: Vec<(PathBuf, VideoReader)>,
}

impl VideoCache {
    const CAPACITY: usize = 8;

    fn get(&mut self, path: &Path) -> Result<&mut VideoReader> {
        if let Some(i) = self.open.iter().position(|(p, _)| p == path) {
            let entry = self.open.remove(i);
            self.open.push(entry);
        } else {
            let reader = VideoReader::open(path)?;
            if self.open.len() >= Self::CAPACITY {
                self.open.remove(0);
            }
            self.open.push((path.to_path_buf(), reader));
        }
        Ok(&mut self.open.last_mut().expect("just pushed").1)
    }
}

impl LeRobotDataset {
    fn decode_png(&self, camera: &str, row: usize, size: Option<(u32, u32)>) -> Result<RgbImage> {
        let &(file, pos) = self.row_location.get(row).ok_or_else(|| self.out_of_range(row))?;
        let path = inside_root(&self.root, &self.data_files[file as usize])?;
        let bytes = crate::columns::read_image_cell(&path, camera, pos as usize)?;
        let img = RgbImage::from_png(&bytes)
            .map_err(|m| DataError::inconsistent(&path, format!("`{camera}` row {pos}: {m}")))?;
        let feature = self.info.feature(camera).expect("checked by the caller");
        if img.height as usize != feature.shape[0] || img.width as usize != feature.shape[1] {
            return Err(DataError::inconsistent(
                &path,
                format!("`{camera}` row {pos} is {}x{}, info.json says {}x{}", img.width, img.height, feature.shape[1], feature.shape[0]),
            ));
        }
        Ok(match size {
            Some((w, h)) => img.resize_bilinear(w, h),
            None => img,
        })
    }
}

/// The file the episode table of this dataset's layout is in (named by errors about it).
fn episode_table_path(root: &Path, info: &Info) -> PathBuf {
    if info.version.per_episode_files() { root.join("meta/episodes.jsonl") } else { root.join("meta/episodes") }
}

/// `root/rel`, refused when a symbolic link takes it outside the dataset folder (`rel` itself was
/// checked for `..` and absolute paths when the tables were read). A missing file passes: the
/// reader names it as missing.
pub(crate) fn inside_root(root: &Path, rel: &Path) -> Result<PathBuf> {
    let path = root.join(rel);
    if let (Ok(real), Ok(real_root)) = (path.canonicalize(), root.canonicalize()) {
        if !real.starts_with(&real_root) {
            return Err(DataError::inconsistent(
                &path,
                format!("a symbolic link leads outside the dataset folder (to {}); refused", real.display()),
            ));
        }
    }
    Ok(path)
}

fn template_error(root: &Path, key: &str, t: &str) -> DataError {
    DataError::json(root.join("meta/info.json"), format!("`{key}` template `{t}` has unknown fields or a field wider than 64"))
}

fn read_v2_tables(root: &Path, info: &Info) -> Result<(Vec<Episode>, Vec<String>)> {
    let tasks_path = root.join("meta/tasks.jsonl");
    let mut tasks_rows = Vec::new();
    for (line, row) in read_jsonl(&tasks_path)?.into_iter().enumerate() {
        let idx = row.get("task_index").and_then(|v| v.as_u64());
        let task = row.get("task").and_then(|v| v.as_str());
        match (idx, task) {
            (Some(i), Some(t)) => tasks_rows.push((i as usize, t.to_string())),
            _ => {
                return Err(DataError::json(
                    &tasks_path,
                    format!("line {}: needs `task_index` and `task`", line + 1),
                ));
            }
        }
    }
    let tasks = dense_tasks(&tasks_path, tasks_rows)?;

    let ep_path = root.join("meta/episodes.jsonl");
    let info_path = root.join("meta/info.json");
    let mut episodes = Vec::new();
    let mut from = 0;
    let mut rows = read_jsonl(&ep_path)?;
    rows.sort_by_key(|r| r.get("episode_index").and_then(|v| v.as_u64()).unwrap_or(u64::MAX));
    for row in rows {
        let index = row.get("episode_index").and_then(|v| v.as_u64());
        let length = row.get("length").and_then(|v| v.as_u64());
        let (Some(index), Some(length)) = (index, length) else {
            return Err(DataError::json(&ep_path, "every line needs `episode_index` and `length`"));
        };
        if length > MAX_ROWS as u64 {
            return Err(DataError::json(&ep_path, format!("episode {index}: `length` {length} is above the largest supported {MAX_ROWS}")));
        }
        let (index, length) = (index as usize, length as usize);
        let ep_tasks = row
            .get("tasks")
            .and_then(|v| v.as_array())
            .map(|a| a.iter().filter_map(|t| t.as_str().map(str::to_string)).collect())
            .unwrap_or_default();
        let chunk = index / info.chunks_size;
        let data_file = fill_template(&info.data_path, &[("episode_chunk", chunk), ("episode_index", index)], &[])
            .ok_or_else(|| template_error(root, "data_path", &info.data_path))?;
        let data_file = relative_inside(&info_path, "data_path", &data_file)?;
        let mut videos = BTreeMap::new();
        for cam in info.cameras().filter(|c| c.dtype == Dtype::Video) {
            let t = info.video_path.as_deref().unwrap_or_default();
            let file = fill_template(t, &[("episode_chunk", chunk), ("episode_index", index)], &[("video_key", &cam.key)])
                .ok_or_else(|| template_error(root, "video_path", t))?;
            let file = relative_inside(&info_path, "video_path", &file)?;
            videos.insert(cam.key.clone(), VideoSpan { file, from_timestamp: 0.0 });
        }
        let to = from + length;
        if to > MAX_ROWS {
            return Err(DataError::json(
                &ep_path,
                format!("episode {index}: `length` {length} takes the dataset past the largest supported {MAX_ROWS} frames"),
            ));
        }
        episodes.push(Episode { index, length, tasks: ep_tasks, from, to, data_file, videos });
        from = to;
    }
    Ok((episodes, tasks))
}

fn dense_tasks(path: &Path, mut rows: Vec<(usize, String)>) -> Result<Vec<String>> {
    rows.sort_by_key(|r| r.0);
    for (i, (idx, _)) in rows.iter().enumerate() {
        if *idx != i {
            return Err(DataError::inconsistent(path, format!("task indices are not 0..{}: found {idx} at position {i}", rows.len())));
        }
    }
    Ok(rows.into_iter().map(|r| r.1).collect())
}

fn read_v3_tables(root: &Path, info: &Info) -> Result<(Vec<Episode>, Vec<String>)> {
    let tasks_path = root.join("meta/tasks.parquet");
    let t = read_columns(&tasks_path, None)?;
    let idx = t.ints("task_index")?;
    let name_col = ["task", "__index_level_0__"]
        .into_iter()
        .find(|c| t.has(c))
        .ok_or_else(|| DataError::inconsistent(&tasks_path, "no `task` string column"))?;
    let names = t.strings(name_col)?;
    let tasks = dense_tasks(&tasks_path, idx.into_iter().map(|i| i.max(0) as usize).zip(names).collect())?;

    let ep_dir = root.join("meta/episodes");
    let info_path = root.join("meta/info.json");
    let mut files = Vec::new();
    let chunks = std::fs::read_dir(&ep_dir).map_err(|e| {
        if e.kind() == std::io::ErrorKind::NotFound {
            DataError::Missing { path: ep_dir.clone(), what: "a v3.0 dataset keeps its episode table here".into() }
        } else {
            DataError::io(&ep_dir, e)
        }
    })?;
    for chunk in chunks {
        let chunk = chunk.map_err(|e| DataError::io(&ep_dir, e))?.path();
        if chunk.is_dir() {
            for f in std::fs::read_dir(&chunk).map_err(|e| DataError::io(&chunk, e))? {
                let f = f.map_err(|e| DataError::io(&chunk, e))?.path();
                if f.extension().is_some_and(|x| x == "parquet") {
                    files.push(f);
                }
            }
        }
    }
    files.sort();
    if files.is_empty() {
        return Err(DataError::Missing { path: ep_dir, what: "no episode parquet files".into() });
    }
    let cams: Vec<String> = info.cameras().filter(|c| c.dtype == Dtype::Video).map(|c| c.key.clone()).collect();
    let mut episodes = Vec::new();
    for f in files {
        let mut cols = vec![
            "episode_index".to_string(),
            "tasks".into(),
            "length".into(),
            "data/chunk_index".into(),
            "data/file_index".into(),
            "dataset_from_index".into(),
            "dataset_to_index".into(),
        ];
        for c in &cams {
            for k in ["chunk_index", "file_index", "from_timestamp"] {
                cols.push(format!("videos/{c}/{k}"));
            }
        }
        let names: Vec<&str> = cols.iter().map(String::as_str).collect();
        let t = read_columns(&f, Some(&names))?;
        let ep_index = t.ints("episode_index")?;
        let ep_tasks = t.string_lists("tasks")?;
        let length = t.ints("length")?;
        let chunk = t.ints("data/chunk_index")?;
        let file = t.ints("data/file_index")?;
        let from = t.ints("dataset_from_index")?;
        let to = t.ints("dataset_to_index")?;
        let mut vids = Vec::new();
        for c in &cams {
            vids.push((
                c,
                t.ints(&format!("videos/{c}/chunk_index"))?,
                t.ints(&format!("videos/{c}/file_index"))?,
                t.floats64(&format!("videos/{c}/from_timestamp"))?,
            ));
        }
        for i in 0..t.rows() {
            let nonneg = |v: i64, what: &str| -> Result<usize> {
                usize::try_from(v).map_err(|_| DataError::inconsistent(&f, format!("row {i}: negative {what} {v}")))
            };
            let (fr, tt) = (nonneg(from[i], "dataset_from_index")?, nonneg(to[i], "dataset_to_index")?);
            let len = nonneg(length[i], "length")?;
            if tt < fr || tt - fr != len {
                return Err(DataError::inconsistent(
                    &f,
                    format!("episode {}: rows [{fr}, {tt}) disagree with length {len}", ep_index[i]),
                ));
            }
            let data_file = fill_template(
                &info.data_path,
                &[("chunk_index", nonneg(chunk[i], "chunk")?), ("file_index", nonneg(file[i], "file")?)],
                &[],
            )
            .ok_or_else(|| template_error(root, "data_path", &info.data_path))?;
            let data_file = relative_inside(&info_path, "data_path", &data_file)?;
            if tt > MAX_ROWS {
                return Err(DataError::inconsistent(&f, format!("episode {}: `dataset_to_index` {tt} is above the largest supported {MAX_ROWS}", ep_index[i])));
            }
            let mut videos = BTreeMap::new();
            for (c, vc, vf, vt) in &vids {
                let t = info.video_path.as_deref().unwrap_or_default();
                let p = fill_template(
                    t,
                    &[("chunk_index", nonneg(vc[i], "chunk")?), ("file_index", nonneg(vf[i], "file")?)],
                    &[("video_key", c)],
                )
                .ok_or_else(|| template_error(root, "video_path", t))?;
                let file = relative_inside(&info_path, "video_path", &p)?;
                videos.insert((*c).clone(), VideoSpan { file, from_timestamp: vt[i] });
            }
            episodes.push(Episode {
                index: nonneg(ep_index[i], "episode_index")?,
                length: len,
                tasks: ep_tasks[i].clone(),
                from: fr,
                to: tt,
                data_file,
                videos,
            });
        }
    }
    episodes.sort_by_key(|e| e.index);
    Ok((episodes, tasks))
}

type RowLocations = (FrameTable, Vec<PathBuf>, Vec<(u32, u32)>);

fn read_frames(root: &Path, info: &Info, episodes: &[Episode]) -> Result<RowLocations> {
    let mut files: Vec<&PathBuf> = episodes.iter().map(|e| &e.data_file).collect();
    files.sort();
    files.dedup();
    let vector_features: Vec<(String, usize)> =
        info.vector_features().map(|f| (f.key.clone(), f.width())).collect();
    let mut cols: Vec<&str> = crate::meta::DEFAULT_COLUMNS.to_vec();
    cols.extend(vector_features.iter().map(|(k, _)| k.as_str()));
    let total = episodes.iter().map(|e| e.to).max().unwrap_or(0);
    // The episode table sizes the frame table: check it against the rows the files hold (their
    // parquet footers) before allocating anything by it.
    let mut held = 0usize;
    for rel in &files {
        held = held.saturating_add(crate::columns::row_count(&inside_root(root, rel)?)?);
    }
    if total > held {
        let last = episodes.iter().max_by_key(|e| e.to).expect("total > 0 has an episode");
        return Err(DataError::inconsistent(
            episode_table_path(root, info),
            format!("episode {} ends at row {total}, but the data files hold {held} rows", last.index),
        ));
    }
    let mut t = FrameTable {
        timestamp: vec![0.0; total],
        frame_index: vec![-1; total],
        episode_index: vec![-1; total],
        task_index: vec![0; total],
        vectors: BTreeMap::new(),
    };
    let mut filled = vec![false; total];
    let mut locations = vec![(0u32, 0u32); total];
    let file_list: Vec<PathBuf> = files.iter().map(|f| (*f).clone()).collect();
    for (file_no, rel) in files.into_iter().enumerate() {
        let path = inside_root(root, rel)?;
        let c = read_columns(&path, Some(&cols))?;
        let index = c.ints("index")?;
        let ts = c.floats64("timestamp")?;
        let fi = c.ints("frame_index")?;
        let ei = c.ints("episode_index")?;
        let ti = c.ints("task_index")?;
        let mut vecs = Vec::with_capacity(vector_features.len());
        for (k, w) in &vector_features {
            // Read (and so checked against info.json's width) before it sizes the table.
            vecs.push(c.vectors(k, *w)?);
            t.vectors.entry(k.clone()).or_insert_with(|| (*w, vec![0.0; total * w]));
        }
        for r in 0..c.rows() {
            let g = usize::try_from(index[r])
                .ok()
                .filter(|g| *g < total)
                .ok_or_else(|| DataError::inconsistent(&path, format!("row {r}: index {} is outside 0..{total}", index[r])))?;
            if filled[g] {
                return Err(DataError::inconsistent(&path, format!("index {g} appears twice")));
            }
            filled[g] = true;
            locations[g] = (file_no as u32, r as u32);
            t.timestamp[g] = ts[r] as f32;
            t.frame_index[g] = fi[r];
            t.episode_index[g] = ei[r];
            t.task_index[g] = ti[r];
            for ((k, w), v) in vector_features.iter().zip(&vecs) {
                let dst = &mut t.vectors.get_mut(k).expect("allocated above").1;
                dst[g * w..(g + 1) * w].copy_from_slice(&v[r * w..(r + 1) * w]);
            }
        }
    }
    for (k, w) in &vector_features {
        t.vectors.entry(k.clone()).or_insert_with(|| (*w, Vec::new()));
    }
    for ep in episodes {
        for g in ep.from..ep.to {
            let data = root.join(&ep.data_file);
            if !filled[g] {
                return Err(DataError::inconsistent(&data, format!("episode {}: row {g} is missing", ep.index)));
            }
            if t.episode_index[g] != ep.index as i64 {
                return Err(DataError::inconsistent(
                    &data,
                    format!("row {g} belongs to episode {}, the episode table says {}", t.episode_index[g], ep.index),
                ));
            }
            if t.frame_index[g] != (g - ep.from) as i64 {
                return Err(DataError::inconsistent(
                    &data,
                    format!("row {g}: frame_index {} where {} was expected", t.frame_index[g], g - ep.from),
                ));
            }
        }
    }
    Ok((t, file_list, locations))
}
