//! Property tests of the model's building blocks (issue 5, item 4): Gram-Schmidt, top-C
//! selection, mode approximation (V = 0, the reconstructed dW, the rank of its unfoldings) and the
//! GMM head (log-probability, sampling).

use burn::tensor::{Device, Tensor, TensorData};
use proptest::prelude::*;
use speci::config::{Ablation, ResolvedConfig};
use speci::model::codebook::{gram_schmidt, select_top_c};
use speci::model::layers::{AttentionDims, FeedForward, ModeApproxFeedForward, PromptAttention, SelfAttention};
use speci::model::mode_approx::{BranchSlices, ModeApprox};
use speci::model::state::{StateDict, VarBuilder};

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Q of a Householder QR of the columns `cols` (each of length m), signs fixed so diag(R) > 0:
/// an orthogonalisation computed by a different algorithm than Gram-Schmidt.
fn householder_q(cols: &[Vec<f64>]) -> Vec<Vec<f64>> {
    let (n, m) = (cols.len(), cols[0].len());
    let mut r = cols.to_vec();
    let mut reflectors = Vec::with_capacity(n);
    for k in 0..n {
        let x = r[k][k..].to_vec();
        let alpha = -x[0].signum() * dot(&x, &x).sqrt();
        let mut v = x;
        v[0] -= alpha;
        let norm = dot(&v, &v).sqrt();
        v.iter_mut().for_each(|e| *e /= norm);
        for col in r.iter_mut().skip(k) {
            let d = dot(&v, &col[k..]);
            col[k..].iter_mut().zip(&v).for_each(|(c, vi)| *c -= 2.0 * d * vi);
        }
        reflectors.push(v);
    }
    (0..n)
        .map(|j| {
            let mut e = vec![0.0; m];
            e[j] = 1.0;
            for (k, v) in reflectors.iter().enumerate().rev() {
                let d = dot(v, &e[k..]);
                e[k..].iter_mut().zip(v).for_each(|(c, vi)| *c -= 2.0 * d * vi);
            }
            if r[j][j] < 0.0 {
                e.iter_mut().for_each(|c| *c = -*c);
            }
            e
        })
        .collect()
}

/// `rows` x `cols` Gaussian-ish values from a seed (proptest shrinks the seed, not the values).
fn random_matrix(rows: usize, cols: usize, seed: u64) -> Vec<f32> {
    let mut state = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    (0..rows * cols)
        .map(|_| {
            // sum of 4 uniforms, centred: close enough to normal for well-conditioned draws
            (0..4)
                .map(|_| {
                    state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                    (state >> 40) as f32 / (1u64 << 24) as f32
                })
                .sum::<f32>()
                - 2.0
        })
        .collect()
}

/// Orthonormal rows [0, start) from Householder, then [start, n) free.
fn orthonormal_prefix(start: usize, cols: usize, seed: u64) -> Vec<f32> {
    let raw = random_matrix(start, cols, seed);
    let columns: Vec<Vec<f64>> = raw.chunks(cols).map(|c| c.iter().map(|&x| x as f64).collect()).collect();
    if columns.is_empty() {
        return vec![];
    }
    householder_q(&columns).into_iter().flatten().map(|x| x as f32).collect()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    /// Rows that are already orthonormal come back unchanged when they are their own draws.
    #[test]
    fn gram_schmidt_is_idempotent_on_orthonormal_rows(cols in 2usize..9, frac in 0.0f64..1.0, seed in any::<u64>()) {
        let n = 1 + ((cols - 1) as f64 * frac) as usize; // 1..=cols rows
        let rows = orthonormal_prefix(n, cols, seed);
        let start = n / 2;
        let mut k = start;
        let out = gram_schmidt(&rows, cols, start, n, |_| { k += 1; rows[(k - 1) * cols..k * cols].to_vec() }).unwrap();
        prop_assert_eq!(&out[..start * cols], &rows[..start * cols], "kept rows are bit-identical");
        for (a, b) in out.iter().zip(&rows) {
            prop_assert!((a - b).abs() <= 1e-5, "{} vs {}", a, b);
        }
    }

    /// Gram-Schmidt of fresh draws against orthonormal earlier rows equals Householder QR's Q
    /// (the same basis; signs fixed by diag(R) > 0); rows past `end` are zero.
    #[test]
    fn gram_schmidt_agrees_with_householder_qr(cols in 3usize..10, start_frac in 0.0f64..0.5, seed in any::<u64>()) {
        let start = (cols as f64 * start_frac) as usize;
        let end = cols.min(start + 3);
        let n = end + 2;
        let mut rows = orthonormal_prefix(start, cols, seed);
        rows.extend(random_matrix(n - start, cols, seed ^ 1)); // rows >= start: overwritten or zeroed
        let draws = random_matrix(end - start, cols, seed ^ 2);
        let mut it = draws.chunks(cols).map(|c| c.to_vec());
        let out = gram_schmidt(&rows, cols, start, end, |_| it.next().unwrap()).unwrap();
        let columns: Vec<Vec<f64>> = rows[..start * cols].chunks(cols).chain(draws.chunks(cols))
            .map(|c| c.iter().map(|&x| x as f64).collect()).collect();
        let q = householder_q(&columns);
        for k in start..end {
            for j in 0..cols {
                let (a, b) = (out[k * cols + j] as f64, q[k][j]);
                prop_assert!((a - b).abs() <= 1e-4, "row {} col {}: GS {} vs QR {}", k, j, a, b);
            }
        }
        prop_assert!(out[end * cols..].iter().all(|&x| x == 0.0), "rows >= end are zero");
    }

    /// A draw in the span of the earlier rows is degenerate: Gram-Schmidt draws again.
    #[test]
    fn gram_schmidt_restarts_on_degenerate_draws(cols in 3usize..8, scale in 0.5f32..4.0, seed in any::<u64>()) {
        let rows = orthonormal_prefix(2, cols, seed);
        let in_span: Vec<f32> = (0..cols).map(|j| scale * rows[j] - 0.5 * rows[cols + j]).collect();
        let fresh = random_matrix(1, cols, seed ^ 3);
        let mut calls = 0;
        let mut all = rows.clone();
        all.extend(vec![0.0; cols]);
        let out = gram_schmidt(&all, cols, 2, 3, |_| { calls += 1; if calls == 1 { in_span.clone() } else { fresh.clone() } }).unwrap();
        prop_assert_eq!(calls, 2);
        let new = &out[2 * cols..];
        let norm: f32 = new.iter().map(|x| x * x).sum::<f32>().sqrt();
        prop_assert!((norm - 1.0).abs() < 1e-5);
        for r in 0..2 {
            let d: f32 = new.iter().zip(&rows[r * cols..(r + 1) * cols]).map(|(a, b)| a * b).sum();
            prop_assert!(d.abs() < 1e-5, "orthogonal to row {}: {}", r, d);
        }
    }

    /// Top-C weights: non-negative, sum 1, at most C non-zeros, and permuting the slots permutes them.
    #[test]
    fn top_c_weights_are_a_sparse_distribution(b in 1usize..3, n in 1usize..4, e in 2usize..6, slots in 1usize..8,
                                               c_frac in 0.0f64..1.2, seed in any::<u64>(), perm_seed in any::<u64>()) {
        let c = 1 + ((slots as f64 * c_frac) as usize).min(slots);
        let device = Device::flex();
        let q = Tensor::<3>::from_data(TensorData::new(random_matrix(b * n, e, seed), [b, n, e]), &device);
        let keys = random_matrix(slots, e, seed ^ 5);
        let attn = random_matrix(slots, e, seed ^ 6);
        let t2 = |v: Vec<f32>| Tensor::<2>::from_data(TensorData::new(v, [slots, e]), &device);
        let alpha: Vec<f32> = select_top_c(q.clone(), t2(keys.clone()), t2(attn.clone()), c).to_data().try_into_vec_as::<f32>().unwrap();
        let mut perm: Vec<usize> = (0..slots).collect();
        let mut s = perm_seed;
        for i in (1..slots).rev() {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1);
            perm.swap(i, (s >> 33) as usize % (i + 1));
        }
        let permute = |v: &[f32]| perm.iter().flat_map(|&p| v[p * e..(p + 1) * e].to_vec()).collect::<Vec<f32>>();
        let alpha_p: Vec<f32> = select_top_c(q, t2(permute(&keys)), t2(permute(&attn)), c).to_data().try_into_vec_as::<f32>().unwrap();
        for (row, row_p) in alpha.chunks(slots).zip(alpha_p.chunks(slots)) {
            prop_assert!(row.iter().all(|&w| w >= 0.0));
            prop_assert!((row.iter().sum::<f32>() - 1.0).abs() < 1e-5);
            prop_assert!(row.iter().filter(|&&w| w != 0.0).count() <= c.min(slots));
            for (i, &p) in perm.iter().enumerate() {
                prop_assert!((row_p[i] - row[p]).abs() < 1e-6, "slot {} <- {}: {} vs {}", i, p, row_p[i], row[p]);
            }
        }
    }
}

fn tiny(ma_form: &str, task_specific: bool) -> ResolvedConfig {
    let mut cfg = ResolvedConfig::resolve(
        &speci::config::default_configs_dir(),
        "speci",
        "tiny",
        "official",
        Ablation::default(),
    )
    .unwrap();
    cfg.switches.ma_form = serde_json::from_value(serde_json::json!(ma_form)).unwrap();
    cfg.switches.ma_task_specific = task_specific;
    cfg
}

fn bits(t: Tensor<3>) -> Vec<u32> {
    t.to_data().try_into_vec_as::<f32>().unwrap().into_iter().map(|x| (x + 0.0).to_bits()).collect()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(12))]

    /// V = 0 (the initial state): the mode-approximated layers compute exactly their base layers,
    /// bit for bit (MSA and MCA with the CP branches vs plain attention with the same weights; the
    /// CP-MLP vs the plain MLP).
    #[test]
    fn zero_v_gives_the_base_layer_bit_for_bit(seed in 0u64..1000, form in prop::sample::select(vec!["tucker", "cp"]),
                                               task_specific in any::<bool>(), batch in 1usize..3) {
        let cfg = tiny(form, task_specific);
        let device = Device::flex();
        let e = cfg.size.embed_size;
        let dims = AttentionDims { dim: e, heads: cfg.size.num_heads, head_size: cfg.size.head_output_size, dropout: 0.0 };
        let vb = VarBuilder::init(seed, &device);
        let ma = ModeApprox::new(&vb.pp("ma"), &cfg);
        let attn = SelfAttention::new(&vb.pp("attn"), dims, Some(&ma));
        let ff = ModeApproxFeedForward::new(&vb.pp("ff"), e, 4 * e, 0.0, 0.0, &ma).unwrap();
        let mca = PromptAttention::new(&vb.pp("mca"), dims, Some(&ma));
        let state = vb.finish().unwrap().state_dict();
        // The base layers get the same weights under the plain modules' names.
        let rename = |pairs: &[(&str, &str)]| StateDict { tensors: pairs.iter()
            .map(|(to, from)| (to.to_string(), state.tensors[*from].clone())).collect() };
        let plain_attn_vb = VarBuilder::load(rename(&[("qkv.weight", "attn.qkv.weight"),
            ("output_layer.0.weight", "attn.proj.weight"), ("output_layer.0.bias", "attn.proj.bias")]), &device);
        let plain_attn = SelfAttention::new(&plain_attn_vb, dims, None);
        plain_attn_vb.finish().unwrap();
        let plain_ff_vb = VarBuilder::load(rename(&[("net.0.weight", "ff.fc1.weight"), ("net.0.bias", "ff.fc1.bias"),
            ("net.3.weight", "ff.fc2.weight"), ("net.3.bias", "ff.fc2.bias")]), &device);
        let plain_ff = FeedForward::new(&plain_ff_vb, e, 4 * e, 0.0);
        plain_ff_vb.finish().unwrap();
        let plain_mca_vb = VarBuilder::load(rename(&[("q.weight", "mca.q.weight"), ("k.weight", "mca.k.weight"), ("v.weight", "mca.v.weight"),
            ("output_layer.0.weight", "mca.proj.weight"), ("output_layer.0.bias", "mca.proj.bias")]), &device);
        let plain_mca = PromptAttention::new(&plain_mca_vb, dims, None);
        plain_mca_vb.finish().unwrap();

        let n = cfg.size.seq_len * 5;
        let x = Tensor::<3>::from_data(TensorData::new(random_matrix(batch * n, e, seed), [batch, n, e]), &device);
        let mask = speci::model::layers::block_causal_mask(cfg.size.seq_len, 5).to_tensor(&device);
        prop_assert_eq!(bits(attn.forward(x.clone(), Some(&mask), Some(&ma), false)),
                        bits(plain_attn.forward(x.clone(), Some(&mask), None, false)));
        prop_assert_eq!(bits(ff.forward(x.clone(), &ma, false)), bits(plain_ff.forward(x.clone(), false)));
        // MCA (Eq. 7) with per-token prefix keys and values and the aligned prompt mask.
        let prefix = |salt: u64| Tensor::<4>::from_data(TensorData::new(random_matrix(batch * n, e, seed ^ salt), [batch, n, 1, e]), &device);
        let (pk, pv) = (prefix(21), prefix(22));
        let prompt_mask = speci::model::layers::prompt_mask(cfg.size.seq_len, 5, n, speci::config::PromptMask::Aligned).unwrap().to_tensor(&device);
        prop_assert_eq!(bits(mca.forward(x.clone(), Some(&prompt_mask), Some(&ma), Some((pk.clone(), pv.clone())), false)),
                        bits(plain_mca.forward(x, Some(&prompt_mask), None, Some((pk, pv)), false)));
    }
}

/// A ModeApprox (and one attention factor) with every tensor random, V included.
fn random_mode_approx(
    cfg: &ResolvedConfig,
    seed: u64,
) -> (ModeApprox, speci::model::mode_approx::TaskTensor<2, 3>, StateDict) {
    let device = Device::flex();
    let vb = VarBuilder::init(seed, &device);
    let ma = ModeApprox::new(&vb, cfg);
    let _factor = ma.new_factor(&vb.pp("f"), "CP_attention", 4);
    let mut state = vb.finish().unwrap().state_dict();
    for (i, t) in state.tensors.values_mut().enumerate() {
        let n = t.shape.iter().product();
        *t = speci::model::state::HostTensor::f32(t.shape.clone(), random_matrix(1, n, seed ^ (i as u64 + 11)));
    }
    let vb = VarBuilder::load(state.clone(), &device);
    let ma = ModeApprox::new(&vb, cfg);
    let factor = ma.new_factor(&vb.pp("f"), "CP_attention", 4);
    vb.finish().unwrap();
    (ma, factor, state)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(16))]

    /// Eq. (10)-(12): the reconstructed dW_w^T equals the explicit sum of rank-one outer products
    /// sum_r lambda_r q_{r,w} u_r v_r^T (CP) or the dense core contraction U^T (C x_3 p_w) V^T (Tucker),
    /// computed here element by element in f64.
    #[test]
    fn reconstructed_delta_w_equals_the_explicit_sum(seed in any::<u64>(), form in prop::sample::select(vec!["tucker", "cp"]),
                                                       task_specific in any::<bool>(), task_frac in 0.0f64..1.0) {
        let cfg = tiny(form, task_specific);
        let (mut ma, factor, state) = random_mode_approx(&cfg, seed);
        let task = if task_specific { ((cfg.size.n_tasks as f64 * task_frac) as usize).min(cfg.size.n_tasks - 1) } else { 0 };
        ma.set_task(task).unwrap();
        let delta = ma.reconstruct_delta(&factor);
        let got: Vec<f32> = delta.to_data().try_into_vec_as::<f32>().unwrap();
        let (r, e) = (cfg.switches.ma_rank, cfg.size.embed_size);
        let get = |name: &str| state.tensors[name].to_f32();
        let (u, v) = (get("CP_U.weight"), get("CP_V.weight")); // (R, E), (E, R)
        let p_all = get("f.CP_attention");
        let p = |s: usize, w: usize| p_all[task * r * 4 * usize::from(task_specific) + s * 4 + w] as f64;
        for w in 0..4 {
            // S_w (R x R) in f64
            let s: Vec<f64> = match form {
                "tucker" => {
                    let c = get("CP_C");
                    (0..r * r).map(|ij| (0..r).map(|t| c[ij * r + t] as f64 * p(t, w)).sum()).collect()
                }
                _ => {
                    let lam = get("CP_lambda");
                    let lam = |s: usize| lam[task * r * usize::from(task_specific) + s] as f64;
                    (0..r * r).map(|ij| if ij / r == ij % r { lam(ij / r) * p(ij / r, w) } else { 0.0 }).collect()
                }
            };
            for i in 0..e {
                for j in 0..e {
                    let want: f64 = (0..r).flat_map(|a| (0..r).map(move |b| (a, b)))
                        .map(|(a, b)| u[a * e + i] as f64 * s[a * r + b] * v[j * r + b] as f64).sum();
                    let g = got[(w * e + i) * e + j] as f64;
                    prop_assert!((g - want).abs() <= 1e-5 * want.abs().max(1.0), "w {} ({}, {}): {} vs {}", w, i, j, g, want);
                }
            }
        }
    }

    /// Eq. (11) = Eq. (12): the branch V(U(x) S_w) equals x · dW_w^T with dW_w^T reconstructed;
    /// with the CP core the diagonal form of S_w gives the dense product's bits.
    #[test]
    fn the_branch_applies_the_reconstructed_delta_w(seed in any::<u64>(), form in prop::sample::select(vec!["tucker", "cp"]),
                                                    task_specific in any::<bool>(), rows in 1usize..7) {
        let cfg = tiny(form, task_specific);
        let (ma, factor, _) = random_mode_approx(&cfg, seed);
        let device = Device::flex();
        let e = cfg.size.embed_size;
        let x = Tensor::<3>::from_data(TensorData::new(random_matrix(rows, e, seed ^ 5), [1, rows, e]), &device);
        let slices = ma.branch_slices(&factor);
        prop_assert_eq!(matches!(slices, BranchSlices::Diagonal(_)), form == "cp");
        let delta = ma.reconstruct_delta(&factor);
        for w in 0..4 {
            let branch = ma.branch(x.clone(), &slices, w, 0.0, false);
            let dense = ma.branch(x.clone(), &BranchSlices::Dense(ma.slices(&factor)), w, 0.0, false);
            prop_assert_eq!(bits(branch.clone()), bits(dense));
            let explicit = x.clone().matmul(delta.clone().narrow(0, w, 1));
            let (got, want) = (branch.to_data().try_to_vec::<f32>().unwrap(), explicit.to_data().try_to_vec::<f32>().unwrap());
            for (g, t) in got.iter().zip(&want) {
                prop_assert!((g - t).abs() <= 1e-5 * t.abs().max(1.0), "w {}: {} vs {}", w, g, t);
            }
        }
    }

    /// The GMM log-likelihood equals the naive log(sum_k pi_k prod_a N(x_a | mu, sigma)) (in f64).
    #[test]
    fn gmm_log_prob_equals_the_naive_mixture_density(seed in any::<u64>(), modes in 1usize..4, dim in 1usize..5) {
        let device = Device::flex();
        let t3 = |v: Vec<f32>, s: [usize; 3]| Tensor::<3>::from_data(TensorData::new(v, s), &device);
        let t4 = |v: Vec<f32>, s: [usize; 4]| Tensor::<4>::from_data(TensorData::new(v, s), &device);
        let means = random_matrix(modes, dim, seed).iter().map(|x| x * 0.3).collect::<Vec<f32>>();
        let stds = random_matrix(modes, dim, seed ^ 1).iter().map(|x| 0.3 + x.abs() * 0.5).collect::<Vec<f32>>();
        let logits = random_matrix(1, modes, seed ^ 2);
        let action = random_matrix(1, dim, seed ^ 3).iter().map(|x| x * 0.5).collect::<Vec<f32>>();
        let params = speci::model::layers::GmmParams {
            means: t4(means.clone(), [1, 1, modes, dim]), stds: t4(stds.clone(), [1, 1, modes, dim]), logits: t3(logits.clone(), [1, 1, modes]),
        };
        let got = speci::model::layers::gmm_log_prob(&params, t3(action.clone(), [1, 1, dim])).into_scalar::<f32>() as f64;
        let z: f64 = logits.iter().map(|&l| (l as f64).exp()).sum();
        let density: f64 = (0..modes).map(|k| {
            let comp: f64 = (0..dim).map(|a| {
                let (m, s, x) = (means[k * dim + a] as f64, stds[k * dim + a] as f64, action[a] as f64);
                (-0.5 * ((x - m) / s).powi(2)).exp() / (s * (2.0 * std::f64::consts::PI).sqrt())
            }).product();
            (logits[k] as f64).exp() / z * comp
        }).sum();
        prop_assert!((got - density.ln()).abs() <= 1e-5 * density.ln().abs().max(1.0), "{} vs {}", got, density.ln());
    }
}

/// The rank of a dense matrix (rows of equal length), by Gaussian elimination with full pivoting
/// in f64: pivots below `rel_tol` times the largest entry count as zero.
fn matrix_rank(mut rows: Vec<Vec<f64>>, rel_tol: f64) -> usize {
    let scale = rows.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
    let cols = rows.first().map_or(0, Vec::len);
    let mut rank = 0;
    while rank < rows.len().min(cols) {
        let (mut pr, mut pc, mut best) = (rank, 0, 0.0);
        for (r, row) in rows.iter().enumerate().skip(rank) {
            for (c, v) in row.iter().enumerate() {
                if v.abs() > best {
                    (pr, pc, best) = (r, c, v.abs());
                }
            }
        }
        if best <= rel_tol * scale {
            break;
        }
        rows.swap(rank, pr);
        let pivot = rows[rank].clone();
        for row in rows.iter_mut().skip(rank + 1) {
            let f = row[pc] / pivot[pc];
            for (x, p) in row.iter_mut().zip(&pivot) {
                *x -= f * p;
            }
            row[pc] = 0.0;
        }
        rank += 1;
    }
    rank
}

/// The mode-n unfolding of a dense tensor (row-major `values` of `shape`): shape[n] rows, the
/// other axes' entries as columns.
fn unfold(values: &[f64], shape: &[usize], n: usize) -> Vec<Vec<f64>> {
    let mut rows = vec![Vec::with_capacity(values.len() / shape[n]); shape[n]];
    let stride: usize = shape[n + 1..].iter().product();
    for (i, v) in values.iter().enumerate() {
        rows[(i / stride) % shape[n]].push(*v);
    }
    rows
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(12))]

    /// Eq. (10): dW as one tensor over (task, weight w, input i, output j), all tasks' factors
    /// stacked. Its input and output unfoldings (E x 3·4·E) have rank <= R: U and V are shared
    /// by every task and weight. The task and weight unfoldings are bounded by their own sizes
    /// (at most min(tasks, 4R) and min(4, tasks·R)) and say nothing at tiny size, so they are
    /// only checked for being non-zero. Noise of 1e-2 added to the same tensor gives the input
    /// and output unfoldings full rank E, so the rank test can tell.
    #[test]
    fn the_input_and_output_unfoldings_have_rank_at_most_r(seed in any::<u64>(), form in prop::sample::select(vec!["tucker", "cp"])) {
        let cfg = tiny(form, true);
        let (mut ma, factor, _) = random_mode_approx(&cfg, seed);
        let (r, e, tasks) = (cfg.switches.ma_rank, cfg.size.embed_size, cfg.size.n_tasks);
        let mut values = Vec::new();
        for task in 0..tasks {
            ma.set_task(task).unwrap();
            values.extend(ma.reconstruct_delta(&factor).to_data().try_into_vec_as::<f32>().unwrap().into_iter().map(f64::from));
        }
        let shape = [tasks, 4, e, e];
        prop_assert_eq!(values.len(), shape.iter().product::<usize>());
        prop_assert!(r < e, "the case needs R < E to say anything");
        for n in 0..2 {
            prop_assert!(matrix_rank(unfold(&values, &shape, n), 1e-4) >= 1, "mode {}: dW is zero", n);
        }
        for n in 2..4 {
            let rank = matrix_rank(unfold(&values, &shape, n), 1e-4);
            prop_assert!((1..=r).contains(&rank), "mode {}: rank {} not in 1..=R = {}", n, rank, r);
        }
        let noisy: Vec<f64> = values.iter().zip(random_matrix(1, values.len(), seed ^ 99)).map(|(v, z)| v + 1e-2 * z as f64).collect();
        for n in 2..4 {
            prop_assert_eq!(matrix_rank(unfold(&noisy, &shape, n), 1e-4), e, "noisy mode {}", n);
        }
    }

    /// Sampling (the policies' `act`): pick k ~ softmax(logits), then mu_k + std_k * N(0, 1). Over
    /// 6,000 draws the sample mean and variance of every action dimension converge to the
    /// mixture's, sum_k pi_k mu_k and sum_k pi_k (std_k^2 + mu_k^2) - mean^2, within 5 standard
    /// errors (the variance's from the mixture's fourth central moment).
    #[test]
    fn gmm_sample_moments_converge_to_the_mixture(seed in any::<u64>(), batch in 1usize..3, modes in 1usize..4, dim in 1usize..5) {
        let device = Device::flex();
        let (b, k, a) = (batch, modes, dim);
        let means = random_matrix(b * k, a, seed).iter().map(|x| x * 0.5).collect::<Vec<f32>>();
        let stds = random_matrix(b * k, a, seed ^ 1).iter().map(|x| 0.05 + x.abs() * 0.3).collect::<Vec<f32>>();
        let logits = random_matrix(b, k, seed ^ 2);
        let t3 = |v: &Vec<f32>| Tensor::<3>::from_data(TensorData::new(v.clone(), [b, k, a]), &device);
        let params = speci::model::layers::GmmParams { means: t3(&means), stds: t3(&stds), logits: Tensor::<2>::from_data(TensorData::new(logits.clone(), [b, k]), &device) };
        let mut sampler = speci::model::layers::ActionSampler::new(seed);
        let draws = 6000;
        let (mut sum, mut sq) = (vec![0.0f64; b * a], vec![0.0f64; b * a]);
        for _ in 0..draws {
            let x = speci::model::layers::gmm_sample(&params, &mut sampler).to_data().try_into_vec_as::<f32>().unwrap();
            for (i, v) in x.iter().enumerate() {
                sum[i] += *v as f64;
                sq[i] += (*v as f64).powi(2);
            }
        }
        for row in 0..b {
            let z: f64 = (0..k).map(|m| (logits[row * k + m] as f64).exp()).sum();
            let pi = |m: usize| (logits[row * k + m] as f64).exp() / z;
            for d in 0..a {
                let at = |m: usize| (row * k + m) * a + d;
                let mean: f64 = (0..k).map(|m| pi(m) * means[at(m)] as f64).sum();
                let var: f64 = (0..k).map(|m| pi(m) * ((stds[at(m)] as f64).powi(2) + (means[at(m)] as f64).powi(2))).sum::<f64>() - mean * mean;
                let got_mean = sum[row * a + d] / draws as f64;
                // The mixture's fourth central moment: per mode E(X - mean)^4 = g^4 + 6 g^2 s^2 + 3 s^4, g = mu - mean.
                let mu4: f64 = (0..k).map(|m| {
                    let (g, s2) = (means[at(m)] as f64 - mean, (stds[at(m)] as f64).powi(2));
                    pi(m) * (g.powi(4) + 6.0 * g * g * s2 + 3.0 * s2 * s2)
                }).sum();
                let got_var = sq[row * a + d] / draws as f64 - got_mean * got_mean;
                let n = draws as f64;
                prop_assert!((got_mean - mean).abs() <= 5.0 * (var / n).sqrt(), "row {} dim {}: mean {} vs {}", row, d, got_mean, mean);
                prop_assert!((got_var - var).abs() <= 5.0 * ((mu4 - var * var) / n).sqrt() + var / n, "row {} dim {}: variance {} vs {}", row, d, got_var, var);
            }
        }
    }
}
