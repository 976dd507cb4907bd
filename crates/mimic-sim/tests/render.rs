//! Headless rendering at both qualities.

use mimic_sim::aloha::{AlohaEnv, AlohaTask};
use mimic_sim::{RenderQuality, Scene, SimError, scene_path};

fn top_image(quality: RenderQuality) -> Vec<u8> {
    let mut env = AlohaEnv::with_quality(AlohaTask::TransferCube, &["top"], 160, 120, quality).expect("env");
    let obs = env.reset(3).expect("reset");
    let img = &obs.images["top"];
    assert_eq!((img.width, img.height, img.pixels.len()), (160, 120, 160 * 120 * 3));
    img.pixels.clone()
}

#[test]
fn fast_quality_changes_only_the_render_settings() {
    let path = scene_path(AlohaTask::TransferCube.scene_file());
    let reference = Scene::load(&path).expect("loads");
    let fast = Scene::load_with_quality(&path, RenderQuality::Fast).expect("loads fast");
    let (r, f) = (&reference.model().ffi().vis.quality, &fast.model().ffi().vis.quality);
    assert_eq!((r.shadowsize, r.offsamples), (4096, 4));
    assert_eq!((f.shadowsize, f.offsamples), (1024, 0));
    assert_eq!(reference.nq(), fast.nq());
    assert_eq!(reference.timestep(), fast.timestep());

    let (a, b) = (top_image(RenderQuality::Reference), top_image(RenderQuality::Fast));
    let mean = |v: &[u8]| v.iter().map(|&x| f64::from(x)).sum::<f64>() / v.len() as f64;
    let var = a.iter().map(|&x| (f64::from(x) - mean(&a)).powi(2)).sum::<f64>() / a.len() as f64;
    assert!(var > 100.0, "the reference image shows a scene (variance {var})");
    assert_ne!(a, b, "the fast image is rendered differently");
    let mad = a.iter().zip(&b).map(|(&x, &y)| (f64::from(x) - f64::from(y)).abs()).sum::<f64>() / a.len() as f64;
    eprintln!("mean abs difference reference/fast: {mad:.2}");
    assert!(mad < 8.0, "the fast image shows the same scene (mean abs difference {mad})");
}

#[test]
fn draft_quality_turns_every_shadow_off_and_shows_the_same_scene() {
    let path = scene_path(AlohaTask::TransferCube.scene_file());
    let fast = Scene::load_with_quality(&path, RenderQuality::Fast).expect("loads fast");
    let draft = Scene::load_with_quality(&path, RenderQuality::Draft).expect("loads draft");
    let shadows = |s: &Scene| s.model().light_castshadow().to_vec();
    assert!(shadows(&fast).iter().any(|&c| c), "the scene has a light that casts shadows");
    assert!(!shadows(&draft).is_empty() && shadows(&draft).iter().all(|&c| !c), "{:?}", shadows(&draft));
    assert_eq!((draft.nq(), draft.timestep()), (fast.nq(), fast.timestep()));
    let (a, b) = (top_image(RenderQuality::Fast), top_image(RenderQuality::Draft));
    assert_ne!(a, b, "no shadows changes the image");
    let mad = a.iter().zip(&b).map(|(&x, &y)| (f64::from(x) - f64::from(y)).abs()).sum::<f64>() / a.len() as f64;
    eprintln!("mean abs difference fast/draft: {mad:.2}");
    assert!(mad < 8.0, "the draft image shows the same scene (mean abs difference {mad})");
}

#[test]
fn fast_quality_needs_the_shared_scene_file() {
    let dir = std::env::temp_dir().join(format!("mimic-render-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("tmp");
    let main = dir.join("main.xml");
    std::fs::write(&main, "<mujoco><worldbody><geom type=\"sphere\" size=\"0.1\"/></worldbody></mujoco>").expect("write");
    // No scene.xml beside it.
    let err = Scene::load_with_quality(&main, RenderQuality::Fast).expect_err("no scene.xml");
    assert!(matches!(err, SimError::SceneLoad { .. }) && err.to_string().contains("scene.xml"), "{err}");
    // A scene.xml that the model does not include.
    std::fs::write(dir.join("scene.xml"), "<mujoco><visual><quality shadowsize=\"2048\"/></visual></mujoco>").expect("write");
    let err = Scene::load_with_quality(&main, RenderQuality::Fast).expect_err("not included");
    assert!(err.to_string().contains("does not include scene.xml"), "{err}");
    assert!(Scene::load_with_quality(&main, RenderQuality::Reference).is_ok());
    std::fs::remove_dir_all(&dir).ok();
}

/// The scripted expert acting on "chunks" of `every` steps: it looks at the camera only when it
/// starts a chunk, and says so when `lazy` (otherwise it claims to read every frame).
struct ChunkedLooker {
    expert: mimic_sim::expert::ScriptedPolicy,
    every: usize,
    lazy: bool,
    t: usize,
    /// Per step: the frame's bytes summed when the policy looked, `None` for a step it acted on
    /// from its chunk, with whether that step's observation carried a frame.
    seen: std::sync::Arc<std::sync::Mutex<Vec<(Option<u64>, bool)>>>,
}

impl mimic_core::policy::Policy for ChunkedLooker {
    fn name(&self) -> String {
        "chunked looker".into()
    }
    fn reset(&mut self) {
        self.expert.reset();
        self.t = 0;
    }
    fn act(&mut self, obs: &mimic_core::policy::Observation) -> Result<Vec<f32>, mimic_core::policy::PolicyError> {
        let looks = self.t % self.every == 0;
        let frame = obs.images.get("top");
        let sum = looks.then(|| frame.map_or(u64::MAX, |f| f.pixels.iter().enumerate().map(|(i, &p)| (i as u64 + 1) * u64::from(p)).sum()));
        self.seen.lock().expect("lock").push((sum, frame.is_some()));
        self.t += 1;
        self.expert.act(obs)
    }
    fn reads_images_next(&self) -> bool {
        !self.lazy || self.t % self.every == 0
    }
}

#[test]
fn evaluation_renders_only_the_frames_a_chunking_policy_reads() {
    use mimic_sim::eval::{EvalConfig, evaluate};
    let run = |lazy: bool| {
        let seen = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let mut cfg = EvalConfig::new(AlohaTask::TransferCube);
        cfg.episodes = 2;
        cfg.max_steps = 60;
        cfg.cameras = vec!["top".into()];
        cfg.width = 64;
        cfg.height = 48;
        cfg.render_quality = RenderQuality::Draft;
        cfg.policy_uses_images = true;
        let s = seen.clone();
        let report = evaluate(
            &cfg,
            move || {
                let expert = mimic_sim::expert::ScriptedPolicy::new(AlohaTask::TransferCube);
                Ok(Box::new(ChunkedLooker { expert, every: 25, lazy, t: 0, seen: s.clone() }) as Box<dyn mimic_core::policy::Policy>)
            },
            |_, _| {},
        )
        .expect("evaluates");
        let seen = seen.lock().expect("lock").clone();
        (report, seen)
    };
    let (eager, eager_seen) = run(false);
    let (lazy, lazy_seen) = run(true);
    assert_eq!(eager_seen.len(), 120, "two episodes of 60 steps");
    assert_eq!(lazy_seen.len(), 120);
    assert!(eager_seen.iter().all(|&(_, rendered)| rendered), "claiming to read every frame, every step is rendered");
    let looked: Vec<u64> = lazy_seen.iter().filter_map(|&(s, _)| s).collect();
    assert_eq!(looked.len(), 6, "steps 0, 25 and 50 of each episode");
    assert!(looked.iter().all(|&s| s != u64::MAX), "every frame the policy reads is rendered");
    assert_eq!(lazy_seen.iter().filter(|&&(s, rendered)| s.is_none() && rendered).count(), 0, "no frame it skips is rendered");
    let eager_looked: Vec<u64> = eager_seen.iter().filter_map(|&(s, _)| s).collect();
    assert_eq!(looked, eager_looked, "the frames it reads are the same bytes as with every frame rendered");
    assert_ne!(looked[0], looked[3], "the two episodes' seeds put the cube in different places");
    for (a, b) in eager.per_episode.iter().zip(&lazy.per_episode) {
        assert_eq!((a.seed, a.success, a.max_reward, a.steps), (b.seed, b.success, b.max_reward, b.steps));
    }
}
