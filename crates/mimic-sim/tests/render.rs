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
