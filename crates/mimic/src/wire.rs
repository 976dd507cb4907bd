//! The bytes that carry episodes between processes: from a worker process to its parent, and
//! from a rank of an MPI job to rank 0. A message is a length-prefixed JSON header, then the raw
//! bytes of its images in order (the header says how to cut them). f32 values print in JSON as
//! the shortest text that reads back to the same value, so they arrive exactly.

use std::collections::BTreeMap;

use anyhow::Context;

use mimic_core::policy::CameraImage;
use mimic_data::{FrameData, RgbImage};
use mimic_sim::eval::EpisodeResult;

/// How a recorded episode ended.
#[derive(Debug, serde::Serialize, serde::Deserialize)]
pub(crate) struct EpisodeOutcome {
    pub max_reward: u8,
    pub failed: Option<String>,
}

#[derive(serde::Serialize, serde::Deserialize)]
struct FrameHeader {
    vectors: BTreeMap<String, Vec<f32>>,
    task: String,
    /// (key, width, height) of each image, whose bytes follow the header in this order.
    images: Vec<(String, u32, u32)>,
}

fn message<'a>(header: &impl serde::Serialize, blobs: impl IntoIterator<Item = &'a [u8]>) -> anyhow::Result<Vec<u8>> {
    let json = serde_json::to_vec(header)?;
    let mut out = Vec::with_capacity(8 + json.len());
    out.extend((json.len() as u64).to_le_bytes());
    out.extend(json);
    for b in blobs {
        out.extend(b);
    }
    Ok(out)
}

/// Reads a [`message`]: its header, then its blobs with [`MessageReader::take`].
struct MessageReader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> MessageReader<'a> {
    fn open<T: serde::de::DeserializeOwned>(bytes: &'a [u8]) -> anyhow::Result<(T, Self)> {
        let mut r = Self { bytes, at: 0 };
        let n = usize::try_from(u64::from_le_bytes(r.take(8)?.try_into()?))?;
        let header = serde_json::from_slice(r.take(n)?)?;
        Ok((header, r))
    }

    /// The next `n` bytes.
    fn take(&mut self, n: usize) -> anyhow::Result<&'a [u8]> {
        let piece = self.bytes.get(self.at..self.at.checked_add(n).context("cut short")?).context("cut short")?;
        self.at += n;
        Ok(piece)
    }

    /// The next RGB image of `width` x `height`.
    fn pixels(&mut self, width: u32, height: u32) -> anyhow::Result<Vec<u8>> {
        let n = (width as usize).checked_mul(height as usize).and_then(|n| n.checked_mul(3)).context("image too large")?;
        Ok(self.take(n)?.to_vec())
    }
}

/// An episode for its writer: the outcome and each frame's vectors, task and image sizes, then
/// every image's bytes.
pub(crate) fn encode_episode(outcome: &EpisodeOutcome, frames: &[FrameData]) -> anyhow::Result<Vec<u8>> {
    let headers: Vec<FrameHeader> = frames
        .iter()
        .map(|f| FrameHeader {
            vectors: f.vectors.clone(),
            task: f.task.clone(),
            images: f.images.iter().map(|(k, im)| (k.clone(), im.width, im.height)).collect(),
        })
        .collect();
    message(&(outcome, headers), frames.iter().flat_map(|f| f.images.values().map(|im| im.pixels.as_slice())))
}

pub(crate) fn decode_episode(bytes: &[u8]) -> anyhow::Result<(EpisodeOutcome, Vec<FrameData>)> {
    let ((outcome, headers), mut r): ((EpisodeOutcome, Vec<FrameHeader>), _) = MessageReader::open(bytes)?;
    let mut frames = Vec::with_capacity(headers.len());
    for h in headers {
        let mut images = BTreeMap::new();
        for (key, width, height) in h.images {
            images.insert(key, RgbImage { width, height, pixels: r.pixels(width, height)? });
        }
        frames.push(FrameData { vectors: h.vectors, images, task: h.task });
    }
    Ok((outcome, frames))
}

/// Episode results and the frames kept of some of them (one list per video episode).
pub(crate) fn encode_results(per_episode: &[EpisodeResult], video: &[Vec<CameraImage>]) -> anyhow::Result<Vec<u8>> {
    let sizes: Vec<Vec<(u32, u32)>> = video.iter().map(|ep| ep.iter().map(|f| (f.width, f.height)).collect()).collect();
    message(&(per_episode, sizes), video.iter().flatten().map(|f| f.pixels.as_slice()))
}

pub(crate) type Shard = (Vec<EpisodeResult>, Vec<Vec<CameraImage>>);

pub(crate) fn decode_results(bytes: &[u8]) -> anyhow::Result<Shard> {
    let ((episodes, sizes), mut r): ((Vec<EpisodeResult>, Vec<Vec<(u32, u32)>>), _) = MessageReader::open(bytes)?;
    let video = sizes
        .into_iter()
        .map(|ep| ep.into_iter().map(|(width, height)| Ok(CameraImage { width, height, pixels: r.pixels(width, height)? })).collect::<anyhow::Result<Vec<_>>>())
        .collect::<anyhow::Result<Vec<_>>>()?;
    Ok((episodes, video))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_episode_arrives_as_it_was_sent_and_a_cut_message_is_an_error() {
        let mut vectors = BTreeMap::new();
        vectors.insert("action".to_string(), vec![0.1f32, -2.5e-7, 3.0]);
        let mut images = BTreeMap::new();
        images.insert("observation.images.top".to_string(), RgbImage { width: 2, height: 1, pixels: vec![1, 2, 3, 4, 5, 6] });
        let frames = vec![FrameData { vectors, images, task: "t".into() }];
        let bytes = encode_episode(&EpisodeOutcome { max_reward: 3, failed: None }, &frames).unwrap();
        let (outcome, back) = decode_episode(&bytes).unwrap();
        assert_eq!(outcome.max_reward, 3);
        assert_eq!(back[0].vectors, frames[0].vectors);
        assert_eq!(back[0].images["observation.images.top"].pixels, vec![1, 2, 3, 4, 5, 6]);
        let err = decode_episode(&bytes[..bytes.len() - 1]).unwrap_err();
        assert!(err.to_string().contains("cut short"), "{err}");
    }
}
