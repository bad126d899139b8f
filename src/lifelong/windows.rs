//! Training windows (reference_spec.md §1.2): one window per time step t of every demonstration,
//! o_t .. o_{t+T-1} with actions a_t .. a_{t+T-1}, padded past the end by repeating the last
//! frame and action; a seeded order per epoch; batches as the policies' input tensors.

use super::augment::SampleAugment;
use super::demos::SuiteData;
use super::protocol::Augmentation;
use crate::model::layers::perception::Observation;
use crate::util::rng::SplitMix64;
use burn::tensor::{Device, Tensor, TensorData};
use serde::{Deserialize, Serialize};

/// A window: demonstration `demo` of task `task`, starting at step `start`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct WindowRef {
    pub task: u32,
    pub demo: u32,
    pub start: u32,
}

/// Every window of `task`, in file order (demonstration by demonstration, step by step).
pub fn task_windows(data: &SuiteData, task: usize) -> Vec<WindowRef> {
    data.tasks[task]
        .demos
        .iter()
        .enumerate()
        .flat_map(|(d, demo)| {
            (0..demo.len).map(move |t| WindowRef { task: task as u32, demo: d as u32, start: t as u32 })
        })
        .collect()
}

/// The first `n` windows of `task`: ER's `TruncatedSequenceDataset`
/// (the code's buffer: indices 0..n of the task's windows in file order).
pub fn first_windows(data: &SuiteData, task: usize, n: usize) -> Vec<WindowRef> {
    let mut w = task_windows(data, task);
    w.truncate(n);
    w
}

/// The windows of the first `n` demonstrations of `task` (the paper's "trajectories" buffer).
pub fn trajectory_windows(data: &SuiteData, task: usize, n: usize) -> Vec<WindowRef> {
    task_windows(data, task).into_iter().filter(|w| (w.demo as usize) < n).collect()
}

/// A uniformly shuffled copy of `windows` (Fisher-Yates on SplitMix64 at `seed`), cut to `cap`
/// windows when `cap > 0`: one epoch's order (a RandomSampler without replacement).
pub fn epoch_order(windows: &[WindowRef], seed: u64, cap: usize) -> Vec<WindowRef> {
    let mut order = windows.to_vec();
    let mut rng = SplitMix64::new(seed);
    for i in (1..order.len()).rev() {
        order.swap(i, rng.index(i + 1));
    }
    if cap > 0 {
        order.truncate(cap);
    }
    order
}

/// One batch of windows as the policies take it.
#[derive(Debug, Clone)]
pub struct Batch {
    pub obs: Observation,
    /// (B, text_dim).
    pub task_emb: Tensor<2>,
    /// (B, T, 7).
    pub actions: Tensor<3>,
    pub windows: Vec<WindowRef>,
}

/// Assemble `windows` (T = `seq_len` steps each) on `device`; with `augment`, one draw per
/// sample from `rng` (drawn in window order, so the batch is a function of the seed).
pub fn assemble(
    data: &SuiteData,
    windows: &[WindowRef],
    seq_len: usize,
    augment: Option<(&Augmentation, &mut SplitMix64)>,
    device: &Device,
) -> Batch {
    let (b, t, s) = (windows.len(), seq_len, data.image_size);
    let frame = 3 * s * s;
    let mut agent = vec![0f32; b * t * frame];
    let mut wrist = vec![0f32; b * t * frame];
    let (mut joints, mut gripper, mut actions) =
        (Vec::with_capacity(b * t * 7), Vec::with_capacity(b * t * 2), Vec::with_capacity(b * t * 7));
    let mut emb = Vec::new();
    let mut augment = augment;
    for (i, w) in windows.iter().enumerate() {
        let td = &data.tasks[w.task as usize];
        let demo = &td.demos[w.demo as usize];
        emb.extend_from_slice(&td.embedding);
        for k in 0..t {
            let step = (w.start as usize + k).min(demo.len - 1);
            let at = (i * t + k) * frame;
            hwc_to_chw(&demo.agentview[step * frame..(step + 1) * frame], &mut agent[at..at + frame], s);
            hwc_to_chw(&demo.eye_in_hand[step * frame..(step + 1) * frame], &mut wrist[at..at + frame], s);
            joints.extend_from_slice(&demo.joint_states[step]);
            gripper.extend_from_slice(&demo.gripper_states[step]);
            actions.extend_from_slice(&demo.actions[step]);
        }
        if let Some((cfg, rng)) = augment.as_mut() {
            let a = SampleAugment::draw(cfg, rng);
            let span = i * t * frame..(i + 1) * t * frame;
            a.apply(&mut agent[span.clone()], s, cfg.translate_px);
            a.apply(&mut wrist[span], s, cfg.translate_px);
        }
    }
    let text_dim = data.tasks[0].embedding.len();
    let obs = Observation {
        agentview: Tensor::from_data(TensorData::new(agent, [b, t, 3, s, s]), device),
        eye_in_hand: Tensor::from_data(TensorData::new(wrist, [b, t, 3, s, s]), device),
        joint_states: Tensor::from_data(TensorData::new(joints, [b, t, 7]), device),
        gripper_states: Tensor::from_data(TensorData::new(gripper, [b, t, 2]), device),
    };
    Batch {
        obs,
        task_emb: Tensor::from_data(TensorData::new(emb, [b, text_dim]), device),
        actions: Tensor::from_data(TensorData::new(actions, [b, t, 7]), device),
        windows: windows.to_vec(),
    }
}

/// One HWC u8 frame into CHW f32 in [0, 1].
pub fn hwc_to_chw(src: &[u8], dst: &mut [f32], side: usize) {
    let plane = side * side;
    for p in 0..plane {
        for c in 0..3 {
            dst[c * plane + p] = src[p * 3 + c] as f32 / 255.0;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lifelong::demos::{Demo, TaskDemos};

    pub(crate) fn toy_data(lens: &[usize], side: usize) -> SuiteData {
        let files = crate::sim::suites::LiberoFiles::locate().expect("LIBERO files (scripts/setup.sh)");
        let task = files.load_task(crate::sim::suites::SuiteId::LiberoObject, 0).unwrap();
        let demos = lens
            .iter()
            .enumerate()
            .map(|(d, &len)| Demo {
                len,
                agentview: (0..len * side * side * 3).map(|i| (i + d) as u8).collect(),
                eye_in_hand: vec![7; len * side * side * 3],
                joint_states: (0..len).map(|t| [t as f32; 7]).collect(),
                gripper_states: vec![[0.0; 2]; len],
                actions: (0..len).map(|t| [t as f32 + 100.0 * d as f32; 7]).collect(),
            })
            .collect();
        SuiteData {
            image_size: side,
            tasks: vec![TaskDemos { task, text: "t".into(), embedding: vec![0.5; 4], demos }],
        }
    }

    #[test]
    fn one_window_per_step_padded_with_the_last_frame() {
        let data = toy_data(&[3, 2], 2);
        let w = task_windows(&data, 0);
        assert_eq!(w.len(), 5);
        let batch = assemble(&data, &w[2..3], 4, None, &Device::flex());
        let actions = batch.actions.into_data().try_to_vec::<f32>().unwrap();
        // window at step 2 of a 3-step demo: steps 2, 2, 2, 2
        assert_eq!(actions.chunks(7).map(|a| a[0]).collect::<Vec<_>>(), vec![2.0, 2.0, 2.0, 2.0]);
        let b = assemble(&data, &w[3..4], 4, None, &Device::flex());
        assert_eq!(
            b.actions.into_data().try_to_vec::<f32>().unwrap().chunks(7).map(|a| a[0]).collect::<Vec<_>>(),
            vec![100.0, 101.0, 101.0, 101.0]
        );
        assert_eq!(first_windows(&data, 0, 4).len(), 4);
        assert_eq!(trajectory_windows(&data, 0, 1).len(), 3);
    }

    #[test]
    fn epoch_orders_are_seeded_permutations() {
        let data = toy_data(&[30, 20], 2);
        let w = task_windows(&data, 0);
        let a = epoch_order(&w, 1, 0);
        assert_eq!(a, epoch_order(&w, 1, 0));
        assert_ne!(a, epoch_order(&w, 2, 0));
        let mut sorted = a.clone();
        sorted.sort_by_key(|w| (w.demo, w.start));
        assert_eq!(sorted, w);
        assert_eq!(epoch_order(&w, 1, 7), a[..7].to_vec());
    }

    #[test]
    fn pixels_become_chw_in_unit_range() {
        // a 2 x 2 image: red, green / blue, white
        let src = [255u8, 0, 0, 0, 255, 0, 0, 0, 255, 255, 255, 255];
        let mut dst = [0f32; 12];
        hwc_to_chw(&src, &mut dst, 2);
        assert_eq!(dst, [1.0, 0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 1.0, 1.0]);
    }
}
