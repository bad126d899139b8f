//! The whole SPECI policy: seeded initialisation, checkpoint loading across variants, and the
//! codebook's growth (issue 5, items 1, 2 and 4).

mod golden_support;

use burn::tensor::{Device, Distribution, Tensor};
use golden_support::{case_config, Case};
use proptest::prelude::*;
use speci::config::{Ablation, ResolvedConfig};
use speci::model::codebook::slot_window;
use speci::model::layers::perception::Observation;
use speci::model::speci::{checkpoint_variant, SpeciPolicy};
use speci::model::state::{named_values, HostTensor};
use speci::model::state::{to_vec_f32, with_seed};
use speci::model::train::{AdamW, AdamWConfig, Membership};
use speci::model::ModelError;

fn tiny(variant: &str) -> ResolvedConfig {
    ResolvedConfig::resolve(&speci::config::default_configs_dir(), "speci", "tiny", variant, Ablation::default())
        .unwrap()
}

fn dot(a: &[f32], b: &[f32]) -> f64 {
    a.iter().zip(b).map(|(x, y)| *x as f64 * *y as f64).sum()
}

#[test]
fn seeded_init_is_deterministic_and_expands_task_zero() {
    for variant in ["paper", "official"] {
        let cfg = tiny(variant);
        let device = Device::flex();
        let (a, ta) = SpeciPolicy::init(&cfg, 5407, &device).unwrap();
        let (_, tb) = SpeciPolicy::init(&cfg, 5407, &device).unwrap();
        let (_, tc) = SpeciPolicy::init(&cfg, 5408, &device).unwrap();
        // Parameters drawn at build time are bit-identical for the same seed, different for another.
        assert_eq!(ta.state_dict(), tb.state_dict(), "{variant}");
        assert_ne!(ta.state_dict(), tc.state_dict(), "{variant}");
        let cb = a.prompt.as_ref().unwrap();
        let m = cfg.size.skills_per_task;
        for key in &cb.e_k {
            let rows = to_vec_f32(&key.val());
            let e = cfg.size.embed_size;
            for i in 0..cfg.pool_size() {
                for j in 0..cfg.pool_size() {
                    let d = dot(&rows[i * e..(i + 1) * e], &rows[j * e..(j + 1) * e]);
                    let want = if i == j && i < m { 1.0 } else { 0.0 };
                    assert!((d - want).abs() <= 1e-5, "{variant}: <K_{i}, K_{j}> = {d}");
                }
            }
        }
    }
}

#[test]
fn a_checkpoint_of_the_other_variant_is_named_and_not_loaded() {
    let official = Case::open("speci_official_task0").tensors.strip_prefix("param.");
    let paper = Case::open("speci_paper_task0").tensors.strip_prefix("param.");
    assert_eq!(checkpoint_variant(&official), Some("official"));
    assert_eq!(checkpoint_variant(&paper), Some("paper"));
    let cfg = case_config("speci_paper_task0");
    match SpeciPolicy::load(official, &cfg, 0, &Device::flex()) {
        Err(ModelError::WrongVariant { expected, found, problems }) => {
            assert_eq!((expected.as_str(), found.as_str()), ("paper", "official"));
            assert!(problems.missing.iter().any(|(n, _)| n == "CP_lambda"), "{problems}");
            assert!(problems.extra.iter().any(|(n, _)| n == "CP_C"), "{problems}");
        }
        Err(other) => panic!("expected WrongVariant, got {other}"),
        Ok(_) => panic!("an official checkpoint must not load into the paper variant"),
    }
    SpeciPolicy::load(paper, &cfg, 0, &Device::flex()).expect("the paper checkpoint loads into the paper variant");
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(6))]

    /// Paper growth rule: expanding to task k keeps rows [0, kM) bit-identical, makes rows
    /// [kM, (k+1)M) orthonormal and orthogonal to every earlier row, leaves the rest zero, and the
    /// training window grows by exactly M per task.
    #[test]
    fn codebook_expansion_freezes_old_rows_and_adds_orthonormal_ones(seed in 0u64..10_000) {
        let cfg = tiny("paper");
        let device = Device::flex();
        let (policy, _) = SpeciPolicy::init(&cfg, seed, &device).unwrap();
        let mut cb = policy.prompt.unwrap();
        let m = cfg.size.skills_per_task;
        for k in 1..cfg.size.n_tasks {
            let before: Vec<Vec<f32>> = cb.e_p.iter().map(|p| to_vec_f32(&p.val())).chain(cb.e_k.iter().map(|p| to_vec_f32(&p.val()))).collect();
            with_seed(&device, seed + k as u64, || {
                cb.expand(k, |d| to_vec_f32(&burn::tensor::Tensor::<1>::random([d], burn::tensor::Distribution::Normal(0.0, 1.0), &device)))
            }).unwrap();
            let after: Vec<Vec<f32>> = cb.e_p.iter().map(|p| to_vec_f32(&p.val())).chain(cb.e_k.iter().map(|p| to_vec_f32(&p.val()))).collect();
            for (old, new) in before.iter().zip(&after) {
                let width = new.len() / cfg.pool_size();
                prop_assert_eq!(&old[..k * m * width], &new[..k * m * width], "task {}: earlier rows moved", k);
                for i in k * m..(k + 1) * m {
                    for j in 0..(k + 1) * m {
                        let d = dot(&new[i * width..(i + 1) * width], &new[j * width..(j + 1) * width]);
                        let want = if i == j { 1.0 } else { 0.0 };
                        prop_assert!((d - want).abs() <= 1e-5, "task {}: <row {}, row {}> = {}", k, i, j, d);
                    }
                }
                prop_assert!(new[(k + 1) * m * width..].iter().all(|&x| x == 0.0));
            }
            let w = slot_window(cfg.switches.prompt_task_count, k, m, true);
            prop_assert_eq!((w.frozen, w.end), (k * m, (k + 1) * m));
        }
    }
}

#[test]
fn exported_state_dict_round_trips_bit_for_bit() {
    for variant in ["paper", "official"] {
        let name = format!("speci_{variant}_task1");
        let golden = Case::open(&name).tensors.strip_prefix("param.");
        let cfg = case_config(&name);
        let device = Device::flex().autodiff();
        let (policy, table) = SpeciPolicy::load(golden.clone(), &cfg, 1, &device).unwrap();
        // Loaded and exported unchanged: exactly the reference's state dict (names, shapes, bits).
        assert_eq!(table.export(&policy), golden, "{variant}");

        // After a training step (BatchNorm statistics and parameters move), save, reload, and get
        // the same eval outputs bit for bit.
        let mut case = Case::open(&name);
        let obs = case.observation();
        let emb = case.constant::<2>("input.task_emb");
        let out = policy.forward(&obs, emb.clone(), true);
        let (loss, _) = policy.loss(&out, case.constant::<3>("input.actions"));
        let membership = speci::model::train::Membership::for_codebook(&table, cfg.switches.optimize_prompts, 0);
        let mut opt = speci::model::train::AdamW::new(Default::default(), membership);
        let (trained, _) = opt.step(policy, &loss.backward());
        let saved = table.export(&trained);
        assert_ne!(saved, golden, "{variant}: the step changed nothing");
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ckpt.safetensors");
        saved.save(&path).unwrap();
        let (reloaded, _) = SpeciPolicy::load(speci::model::StateDict::load(&path).unwrap(), &cfg, 1, &device).unwrap();
        let a = trained.forward(&obs, emb.clone(), false).head.means;
        let b = reloaded.forward(&obs, emb, false).head.means;
        assert_eq!(to_vec_f32(&a), to_vec_f32(&b), "{variant}");
    }
}

/// reference_spec.md §2.10 "Parameter counts (R=16, E=384, measured)" of the authors' SPECI: the
/// `official` variant at `paper` size has exactly the authors' module sizes.
#[test]
fn official_paper_size_has_the_authors_parameter_counts() {
    let cfg = ResolvedConfig::resolve(
        &speci::config::default_configs_dir(),
        "speci",
        "paper",
        "official",
        Ablation::default(),
    )
    .unwrap();
    let (_, table) = SpeciPolicy::init(&cfg, 0, &Device::flex()).unwrap();
    let count = |pred: &dyn Fn(&str) -> bool| -> usize {
        table.params.iter().filter(|(n, _)| pred(n)).map(|(_, t)| t.shape().iter().product::<usize>()).sum()
    };
    assert_eq!(count(&|n| n.starts_with("temporal_transformer_skill.")), 10_637_824);
    assert_eq!(count(&|n| n.starts_with("temporal_transformer_action.")), 7_685_376);
    assert_eq!(count(&|n| n.starts_with("prompt.")), 614_400);
    assert_eq!(count(&|n| n.starts_with("CP_")), 16_384);
    assert_eq!(count(&|n| n.starts_with("temporal_transformer_action.layers.0.1.output_layer.")), 147_840);
}

/// Training mode with dropout on (the golden cases switch it off): at `quick` size both variants
/// give a finite loss and a gradient for every parameter the forward uses.
#[test]
fn quick_size_trains_with_dropout_on() {
    for variant in ["paper", "official"] {
        let cfg = ResolvedConfig::resolve(
            &speci::config::default_configs_dir(),
            "speci",
            "quick",
            variant,
            Ablation::default(),
        )
        .unwrap();
        let device = Device::flex().autodiff();
        let (policy, table) = SpeciPolicy::init(&cfg, 1, &device).unwrap();
        let s = &cfg.size;
        let (b, t, img) = (2, s.seq_len, s.image_size);
        // The device RNG is process-wide: draw inputs and dropout masks inside a seeded section so
        // the other tests' seeded builds stay reproducible.
        let (loss, value) = with_seed(&device, 2, || {
            let rand = |shape: [usize; 3]| {
                burn::tensor::Tensor::<3>::random(shape, burn::tensor::Distribution::Normal(0.0, 1.0), &device)
            };
            let image =
                || burn::tensor::Tensor::<5>::random([b, t, 3, img, img], burn::tensor::Distribution::Default, &device);
            let obs = speci::model::layers::perception::Observation {
                agentview: image(),
                eye_in_hand: image(),
                joint_states: rand([b, t, 7]),
                gripper_states: rand([b, t, 2]),
            };
            let emb = burn::tensor::Tensor::<2>::random(
                [b, s.text_dim],
                burn::tensor::Distribution::Normal(0.0, 1.0),
                &device,
            );
            let out = policy.forward(&obs, emb, true);
            assert_eq!(out.head.means.dims(), [b, t, s.gmm_modes, 7]);
            let (loss, _) = policy.loss(&out, rand([b, t, 7]).tanh());
            let value = loss.clone().into_scalar::<f32>();
            (loss, value)
        });
        assert!(value.is_finite(), "{variant}: loss {value}");
        let grads = table.grads(&policy, &loss.backward());
        // Dead by construction: the MA attentions' `output_layer`, the unused 1x1 spatial conv
        // (keypoints == channels), and codebook slots the window does not read get no gradient.
        let dead = |n: &str| n.contains("output_layer") || n.contains("_spatial_conv");
        for name in table.params.keys() {
            if !dead(name) {
                assert!(grads.contains_key(name), "{variant}: `{name}` got no gradient");
            }
        }
    }
}

/// `steps` AdamW steps (lr 1e-2, weight decay 0.1, so the decay moves every trainable value) of
/// SPECI at task `k` on random batches, under `membership`; the named values before and after.
fn train_at_task(
    cfg: &ResolvedConfig,
    seed: u64,
    k: usize,
    membership: impl Fn(&speci::model::ParamTable, usize) -> Membership,
    steps: usize,
) -> (std::collections::HashMap<String, HostTensor>, std::collections::HashMap<String, HostTensor>) {
    let device = Device::flex().autodiff();
    let (mut policy, table) = SpeciPolicy::init(cfg, seed, &device).unwrap();
    for task in 1..=k {
        let cb = policy.prompt.as_mut().unwrap();
        with_seed(&device, seed + task as u64, || {
            cb.expand(task, |d| to_vec_f32(&Tensor::<1>::random([d], Distribution::Normal(0.0, 1.0), &device)))
        })
        .unwrap();
    }
    policy.set_task(k).unwrap();
    let frozen = slot_window(cfg.switches.prompt_task_count, k, cfg.size.skills_per_task, true).frozen;
    let mut opt =
        AdamW::new(AdamWConfig { lr: 1e-2, weight_decay: 0.1, ..AdamWConfig::default() }, membership(&table, frozen));
    let before = named_values(&policy, &table);
    let s = &cfg.size;
    for step in 0..steps {
        let loss = with_seed(&device, seed ^ (0xBA7C4 + step as u64), || {
            let obs = Observation::random(2, s.seq_len, s.image_size, &device);
            let emb = Tensor::<2>::random([2, s.text_dim], Distribution::Normal(0.0, 1.0), &device);
            let actions = Tensor::<3>::random([2, s.seq_len, 7], Distribution::Uniform(-0.9, 0.9), &device);
            policy.loss(&policy.forward(&obs, emb, true), actions).0
        });
        policy = opt.step(policy, &loss.backward()).0;
    }
    (before, named_values(&policy, &table))
}

/// Rows [from, to) of a (rows, ...) tensor, as bits.
fn row_bits(t: &HostTensor, from: usize, to: usize) -> Vec<Vec<u32>> {
    let values = t.to_f32();
    let width = values.len() / t.shape[0];
    (from..to.min(t.shape[0]))
        .map(|r| values[r * width..(r + 1) * width].iter().map(|v| v.to_bits()).collect())
        .collect()
}

fn is_task_factor(name: &str) -> bool {
    name == "CP_lambda" || name.ends_with(".CP_attention")
}

fn paper_rule(table: &speci::model::ParamTable, frozen: usize, k: usize) -> Membership {
    Membership::for_codebook(table, true, frozen).with_task_factors(table, k)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(6))]

    /// Training task k (paper rule, weight decay on) leaves every codebook row of tasks < k
    /// bit-identical in all three tensors (keys e_k, attention vectors e_a, prompts e_p) and every
    /// task-specific factor slice of tasks j != k (lambda^j, Q^j of both decoders); the rows of
    /// task k and the slice of task k move; slots of later tasks stay zero. M, the number of
    /// tasks, top-C and k are drawn.
    #[test]
    fn training_task_k_leaves_earlier_rows_and_other_factors_bit_identical(
        seed in 0u64..10_000, m in 1usize..=3, n_tasks in 2usize..=4, top_c in 1usize..=4, k_frac in 0.0f64..1.0,
    ) {
        let mut cfg = tiny("paper");
        cfg.size.skills_per_task = m;
        cfg.size.n_tasks = n_tasks;
        cfg.size.top_c = top_c;
        let k = (1 + ((n_tasks - 1) as f64 * k_frac) as usize).min(n_tasks - 1);
        let (before, after) = train_at_task(&cfg, seed, k, |t, frozen| paper_rule(t, frozen, k), 2);
        let mut prompt_tensors = 0;
        prop_assert!(!before.keys().any(|n| n.ends_with(".mlp_CP")), "paper has no CP-MLP factors; with them, check them too");
        for (name, old) in &before {
            let new = &after[name];
            if name.starts_with("prompt.") {
                prompt_tensors += 1;
                prop_assert_eq!(row_bits(old, 0, k * m), row_bits(new, 0, k * m), "{}: rows of tasks < {} moved", name, k);
                for (r, (o, n)) in row_bits(old, k * m, (k + 1) * m).iter().zip(row_bits(new, k * m, (k + 1) * m)).enumerate() {
                    prop_assert!(o != &n, "{}: row {} of task {} did not train", name, k * m + r, k);
                }
                let rest = row_bits(new, (k + 1) * m, usize::MAX);
                prop_assert!(rest.iter().flatten().all(|&b| b == 0), "{}: a later task's slot is not zero", name);
            } else if is_task_factor(name) {
                for task in 0..n_tasks {
                    let same = row_bits(old, task, task + 1) == row_bits(new, task, task + 1);
                    prop_assert_eq!(same, task != k, "{}: task {} slice {}", name, task, if same { "unchanged" } else { "moved" });
                }
            }
        }
        prop_assert_eq!(prompt_tensors, 3 * cfg.size.num_layers, "e_k, e_a, e_p per skill layer");
    }
}

/// The check above can fail: without the freezing rule (every row in the optimizer) weight decay
/// alone moves the rows of earlier tasks and the other tasks' factors.
#[test]
fn without_the_freezing_rule_earlier_rows_move() {
    let cfg = tiny("paper");
    let (before, after) = train_at_task(&cfg, 1, 1, |_, _| Membership::default(), 1);
    let m = cfg.size.skills_per_task;
    for name in ["prompt.e_k_0", "prompt.e_a_0", "prompt.e_p_0"] {
        assert_ne!(row_bits(&before[name], 0, m), row_bits(&after[name], 0, m), "{name}");
    }
    assert_ne!(row_bits(&before["CP_lambda"], 0, 1), row_bits(&after["CP_lambda"], 0, 1));
}
