//! `speci demo` (src/data/demo.rs): expert demonstrations land in a LeRobot dataset that reads
//! back with the task's instruction, one episode per successful seed, every frame rendered.
use speci::data::demo::{record_demos, DemoRecording};
use speci::data::lerobot::{DatasetReader, FeatureNames};
use speci::sim::suites::{LiberoFiles, SuiteId};

#[test]
fn expert_demonstrations_read_back_as_a_dataset() {
    let task = LiberoFiles::locate().unwrap().load_task(SuiteId::LiberoObject, 0).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("demo");
    let summary = record_demos(&root, std::slice::from_ref(&task), DemoRecording::new(2, 32)).unwrap();
    assert_eq!(
        summary.recorded,
        vec![(task.name.clone(), vec![0, 1])],
        "seeds 0 and 1 solve this task (reports/experts)"
    );
    let reader = DatasetReader::open(&root, FeatureNames::preset("speci").unwrap()).unwrap();
    assert_eq!(reader.num_episodes(), 2);
    assert_eq!(reader.tasks(), std::slice::from_ref(&task.instruction));
    let episodes = reader.read_all().unwrap();
    for e in &episodes {
        assert!(e.len() > 10, "an expert episode takes more than 10 steps");
        let obs = e.observation(0);
        assert_eq!((obs.agentview_rgb.height, obs.agentview_rgb.width), (32, 32));
        assert!(
            obs.agentview_rgb.rgb.iter().any(|&v| v != obs.agentview_rgb.rgb[0]),
            "the frame is rendered, not blank"
        );
    }
    // The same seeds again give the same frames (determinism of expert, physics and renderer).
    let again = dir.path().join("again");
    record_demos(&again, std::slice::from_ref(&task), DemoRecording::new(2, 32)).unwrap();
    let other = DatasetReader::open(&again, FeatureNames::preset("speci").unwrap()).unwrap().read_all().unwrap();
    assert_eq!(other.len(), episodes.len());
    for (a, b) in episodes.iter().zip(&other) {
        assert_eq!(a.len(), b.len());
        assert_eq!(a.observation(a.len() - 1), b.observation(b.len() - 1));
    }
}

/// DART recording: the executed action is perturbed and the recorded label stays the expert's,
/// so the labels differ from what was executed and the episode is a different one; the expert
/// still succeeds, and `dart_std` 0 records exactly the default dataset.
#[test]
fn dart_records_the_experts_corrections() {
    use speci::sim::env::{EnvConfig, RapierEnv};
    use speci::sim::expert::{run_episode, ExpertConfig};
    let task = LiberoFiles::locate().unwrap().load_task(SuiteId::LiberoObject, 0).unwrap();
    let mut env = RapierEnv::new(EnvConfig::default(), None);
    let clean = run_episode(&mut env, &task, 0, ExpertConfig::default(), |_, _, _| {}).unwrap();
    let mut dart = ExpertConfig::default();
    dart.noise.dart_std = 0.1;
    let mut executed_ee = Vec::new();
    let noisy = run_episode(&mut env, &task, 0, dart, |obs, _, _| executed_ee.push(obs.ee_states)).unwrap();
    assert!(clean.success && noisy.success, "the expert corrects perturbations of 0.1");
    assert_ne!(clean.actions, noisy.actions, "the labels react to the perturbed states");
    let mut clean_ee = Vec::new();
    run_episode(&mut env, &task, 0, ExpertConfig::default(), |obs, _, _| clean_ee.push(obs.ee_states)).unwrap();
    assert_ne!(clean_ee[1..6], executed_ee[1..6], "the executed motion is perturbed from the first step");
    let mut off = ExpertConfig::default();
    off.noise.dart_std = 0.0;
    assert_eq!(run_episode(&mut env, &task, 0, off, |_, _, _| {}).unwrap(), clean);
    let dir = tempfile::tempdir().unwrap();
    let bad = DemoRecording {
        expert: ExpertConfig {
            noise: {
                let mut n = dart.noise;
                n.dart_std = f64::NAN;
                n
            },
            ..dart
        },
        ..DemoRecording::new(1, 32)
    };
    let err = record_demos(&dir.path().join("bad"), std::slice::from_ref(&task), bad).unwrap_err();
    assert!(err.to_string().contains("dart_std"), "{err}");
}
