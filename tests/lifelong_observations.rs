//! What a policy sees in closed loop is what it was trained on. For the same simulator state,
//! the evaluator's observation tensors (`lifelong::eval::to_model_obs`) equal the training
//! windows' (`lifelong::windows::assemble` over the recorded LeRobot dataset) bit for bit in
//! every modality, and an environment reset at a demonstration's seed shows the
//! demonstration's first frame. A mismatch here (an image flip, a channel order, a
//! normalisation, a state field) would make every closed-loop number meaningless while the
//! training loss looked fine.

use burn::tensor::Device;
use speci::config::InstructionText;
use speci::data::demo::{record_demos, DemoRecording};
use speci::lifelong::demos::load_suite;
use speci::lifelong::eval::to_model_obs;
use speci::lifelong::windows::{assemble, WindowRef};
use speci::model::layers::perception::Observation;
use speci::model::state::to_vec_f32;
use speci::sim::env::{Env, EnvConfig, RapierEnv};
use speci::sim::expert::{run_episode, ExpertConfig};
use speci::sim::render::{RenderOptions, Renderer};

const SIDE: usize = 32;

fn modalities(o: &Observation) -> [(&'static str, Vec<f32>); 4] {
    [
        ("agentview", to_vec_f32(&o.agentview)),
        ("eye_in_hand", to_vec_f32(&o.eye_in_hand)),
        ("joint_states", to_vec_f32(&o.joint_states)),
        ("gripper_states", to_vec_f32(&o.gripper_states)),
    ]
}

fn assert_same(live: &Observation, window: &Observation, what: &str) {
    for ((name, a), (_, b)) in modalities(live).into_iter().zip(modalities(window)) {
        assert_eq!(a.len(), b.len(), "{what}: {name} sizes");
        let worst = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0f32, f32::max);
        assert!(a == b, "{what}: {name} differs between the evaluator and the dataset (max |diff| {worst})");
    }
}

fn camera_env() -> RapierEnv {
    let renderer = Renderer::new(RenderOptions::default()).unwrap();
    RapierEnv::new(EnvConfig { image_size: SIDE, ..EnvConfig::default() }, Some(Box::new(renderer)))
}

#[test]
fn the_evaluators_observations_are_the_training_windows() {
    let tasks = speci::lifelong::run::suite_tasks("libero_object", &[0]).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let summary = record_demos(&dir.path().join("demos"), &tasks, DemoRecording::new(1, SIDE)).unwrap();
    let seed = summary.recorded[0].1[0];
    let text = InstructionText::Filename;
    let data = load_suite(&summary.root, &tasks, text, SIDE, &speci::model::text::default_cache_path()).unwrap();
    let demo = &data.tasks[0].demos[0];
    let device = Device::flex();
    let window = |s: usize| assemble(&data, &[WindowRef { task: 0, demo: 0, start: s as u32 }], 1, None, &device).obs;

    // The recorder's observations again (the expert is deterministic), as the evaluator converts them.
    let mut env = camera_env();
    let mut seen = Vec::new();
    run_episode(&mut env, &tasks[0], seed, ExpertConfig::default(), |obs, _, _| seen.push(obs.clone())).unwrap();
    assert_eq!(seen.len(), demo.len, "the rerun expert takes the recorded number of steps");
    for (s, obs) in seen.iter().enumerate() {
        assert_same(&to_model_obs(std::slice::from_ref(obs), SIDE, &device), &window(s), &format!("step {s}"));
    }

    // An evaluator's environment (its own max_steps) reset at the demonstration's seed.
    let mut fresh = camera_env();
    fresh.config.max_steps = 155;
    let first = fresh.reset(&tasks[0], seed).unwrap();
    assert_same(&to_model_obs(&[first], SIDE, &device), &window(0), "the first frame after reset");
}
