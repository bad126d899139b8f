//! `speci demo` (src/data/demo.rs): expert demonstrations land in a LeRobot dataset that reads
//! back with the task's instruction, one episode per successful seed, every frame rendered.
use speci::config::InstructionText;
use speci::data::demo::{record_demos, MAX_SEEDS_PER_DEMO};
use speci::data::lerobot::{DatasetReader, FeatureNames};
use speci::sim::suites::{LiberoFiles, SuiteId};

#[test]
fn expert_demonstrations_read_back_as_a_dataset() {
    let task = LiberoFiles::locate().unwrap().load_task(SuiteId::LiberoObject, 0).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("demo");
    let summary =
        record_demos(&root, std::slice::from_ref(&task), 2, 0, 32, MAX_SEEDS_PER_DEMO, InstructionText::Filename)
            .unwrap();
    assert_eq!(
        summary.recorded,
        vec![(task.name.clone(), vec![0, 1])],
        "seeds 0 and 1 solve this task (reports/experts)"
    );
    let reader = DatasetReader::open(&root, FeatureNames::preset("speci").unwrap()).unwrap();
    assert_eq!(reader.num_episodes(), 2);
    assert_eq!(reader.tasks(), [task.instruction.clone()]);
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
    record_demos(&again, std::slice::from_ref(&task), 2, 0, 32, MAX_SEEDS_PER_DEMO, InstructionText::Filename).unwrap();
    let other = DatasetReader::open(&again, FeatureNames::preset("speci").unwrap()).unwrap().read_all().unwrap();
    assert_eq!(other.len(), episodes.len());
    for (a, b) in episodes.iter().zip(&other) {
        assert_eq!(a.len(), b.len());
        assert_eq!(a.observation(a.len() - 1), b.observation(b.len() - 1));
    }
}
