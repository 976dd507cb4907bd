//! Episode splits and the batch loader on the v3.0 fixture.

use std::collections::BTreeSet;
use std::sync::Arc;

use mimic_core::config::EpisodeSplit;
use mimic_data::{LeRobotDataset, Loader, LoaderConfig, Split};

mod common;

fn dataset() -> Arc<LeRobotDataset> {
    Arc::new(LeRobotDataset::open(&common::fixture("tiny_v30_a")).expect("fixture opens"))
}

#[test]
fn splits_by_fraction_and_by_list() {
    let ds = dataset();
    let s = Split::new(&ds, &EpisodeSplit::HeldOutFraction(0.25)).expect("split");
    assert_eq!((s.train.clone(), s.held_out.clone()), (vec![0, 1, 2], vec![3]));
    let s = Split::new(&ds, &EpisodeSplit::HeldOutFraction(0.1)).expect("split");
    assert_eq!(s.held_out, vec![3], "a positive fraction holds out at least one episode");
    assert!(Split::new(&ds, &EpisodeSplit::HeldOutFraction(0.99)).is_err(), "nothing left to train on");
    let s = Split::new(&ds, &EpisodeSplit::Explicit { train: None, held_out: vec![1] }).expect("split");
    assert_eq!((s.train.clone(), s.held_out.clone()), (vec![0, 2, 3], vec![1]));
    let e = Split::new(&ds, &EpisodeSplit::Explicit { train: None, held_out: vec![9] }).expect_err("unknown");
    assert!(e.to_string().contains("episode 9 is not in the dataset"), "{e}");
    let rows = Split::rows(&ds, &[1]);
    assert_eq!(rows, (30..61).collect::<Vec<_>>());
}

fn epoch_rows(ds: &Arc<LeRobotDataset>, rows: &[usize], cfg: &LoaderConfig, epoch: u64) -> Vec<Vec<usize>> {
    Loader::epoch(ds.clone(), rows, epoch, cfg).map(|b| b.expect("batch").rows).collect()
}

#[test]
fn an_epoch_serves_each_training_row_once_and_never_a_held_out_one() {
    let ds = dataset();
    let split = Split::new(&ds, &EpisodeSplit::HeldOutFraction(0.25)).expect("split");
    let train = Split::rows(&ds, &split.train);
    let held: BTreeSet<usize> = Split::rows(&ds, &split.held_out).into_iter().collect();
    let cfg = LoaderConfig { batch_size: 16, images: false, workers: 3, ..LoaderConfig::default() };
    let batches = epoch_rows(&ds, &train, &cfg, 0);
    assert_eq!(batches.len(), train.len().div_ceil(16));
    let served: Vec<usize> = batches.concat();
    assert_eq!(served.len(), train.len());
    assert_eq!(served.iter().copied().collect::<BTreeSet<_>>(), train.iter().copied().collect());
    assert!(served.iter().all(|r| !held.contains(r)));
    assert_ne!(served, train, "shuffled");

    // Same seed and epoch: same batches, whatever the number of workers.
    let one = LoaderConfig { workers: 1, ..cfg.clone() };
    assert_eq!(epoch_rows(&ds, &train, &one, 0), batches);
    assert_ne!(epoch_rows(&ds, &train, &cfg, 1), batches, "a new epoch reshuffles");
    let other = LoaderConfig { seed: 5, ..cfg.clone() };
    assert_ne!(epoch_rows(&ds, &train, &other, 0), batches, "another seed, another order");
    let dropped = LoaderConfig { drop_last: true, ..cfg };
    assert!(epoch_rows(&ds, &train, &dropped, 0).iter().all(|b| b.len() == 16));
}

#[test]
fn batches_hold_what_samples_hold() {
    let ds = dataset();
    let rows: Vec<usize> = (0..ds.len()).collect();
    let cfg = LoaderConfig { batch_size: 5, chunk: 10, workers: 2, ..LoaderConfig::default() };
    let mut loader = Loader::epoch(ds.clone(), &rows, 0, &cfg);
    let b = loader.next().expect("a batch").expect("decodes");
    assert_eq!(b.len(), 5);
    assert_eq!((b.action_dim, b.chunk), (14, 10));
    let (h, w, pixels) = &b.images["observation.images.top"];
    assert_eq!((*h, *w, pixels.len()), (96, 128, 5 * 3 * 96 * 128));
    for (i, &r) in b.rows.iter().enumerate() {
        let s = ds.sample(r, 10, true).expect("sample");
        assert_eq!(&b.action[i * 140..(i + 1) * 140], s.action.concat().as_slice());
        assert_eq!(&b.action_is_pad[i * 10..(i + 1) * 10], s.action_is_pad.as_slice());
        let (sw, state) = &b.observation["observation.state"];
        assert_eq!(&state[i * sw..(i + 1) * sw], s.observation["observation.state"].as_slice());
        let img = s.images["observation.images.top"].to_chw_f32();
        assert_eq!(&pixels[i * img.len()..(i + 1) * img.len()], img.as_slice());
    }

    let small = LoaderConfig { image_size: Some((48, 64)), ..cfg };
    let b = Loader::epoch(ds.clone(), &rows, 0, &small).next().expect("batch").expect("decodes");
    let (h, w, pixels) = &b.images["observation.images.top"];
    assert_eq!((*h, *w, pixels.len()), (48, 64, 5 * 3 * 48 * 64));
    assert!(pixels.iter().all(|p| (0.0..=1.0).contains(p)));
    // The resized frame keeps the picture: its channel means stay close to the full frame's.
    let full = ds.sample(b.rows[0], 1, true).expect("sample").images["observation.images.top"].channel_means();
    for c in 0..3 {
        let m: f32 = pixels[c * 48 * 64..(c + 1) * 48 * 64].iter().sum::<f32>() / (48.0 * 64.0);
        assert!((f64::from(m) - full[c]).abs() < 0.02, "channel {c}: {m} vs {}", full[c]);
    }
}
