//! Mode approximation of the decoder weights: paper Eq. (10)-(12), reference_spec.md §2.10,
//! §7.7-7.12 (mirrors `reference_py/speci_ref/mode_approx.py`).
//!
//! For a module with `n_w` weight matrices (4 for an attention: q, k, v, o; 8 for an MLP) the
//! update of weight w, in the `y = x W^T` convention, is
//!
//! ```text
//! dW_w^T = U^T · S_w · V^T,   U = CP_U.weight (R x E),  V = CP_V.weight (E x R)
//! ```
//!
//! with the core slice S_w (R x R):
//! * `tucker` (authors' code): S_w = (C x_3 P)[:, :, w] = sum_r C[:, :, r] P[r, w], shared core
//!   C = `CP_C` (R x R x R), per-module factor P (R x n_w);
//! * `cp` (paper Eq. 10): S_w = diag(lambda ⊙ P[:, w]), so dW_w^T = sum_r lambda_r q_{r,w} u_r v_r^T.
//!
//! With `ma_task_specific` the factors P (= Q^k) and lambda^k carry a leading task axis and the
//! active task picks its slice. V starts at zero, so a fresh model computes its base weights exactly.

use crate::config::{MaForm, MaInit, ResolvedConfig};
use crate::model::state::{Init, VarBuilder};
use burn::module::{Module, Param};
use burn::tensor::{module, Tensor};

/// A per-task or shared tensor: `Shared` is the plain shape, `PerTask` has a leading task axis.
#[derive(Module, Debug)]
pub enum TaskTensor<const D: usize, const DT: usize> {
    Shared(Param<Tensor<D>>),
    PerTask(Param<Tensor<DT>>),
}

impl<const D: usize, const DT: usize> TaskTensor<D, DT> {
    /// The slice the active task uses.
    pub fn pick(&self, task: usize) -> Tensor<D> {
        match self {
            TaskTensor::Shared(p) => p.val(),
            TaskTensor::PerTask(p) => {
                let t = p.val();
                let dims = t.dims();
                let mut ranges: Vec<std::ops::Range<usize>> = dims.iter().map(|&d| 0..d).collect();
                ranges[0] = task..task + 1;
                t.slice(ranges.as_slice()).squeeze_dim(0)
            }
        }
    }
}

/// The form of the core (config switch `ma_form`).
#[derive(Module, Debug)]
pub enum Core {
    /// `CP_C`, R x R x R.
    Tucker(Param<Tensor<3>>),
    /// `CP_lambda`, R (or tasks x R).
    Cp(TaskTensor<1, 2>),
}

/// Core slices for [`ModeApprox::branch`].
#[derive(Debug, Clone)]
pub enum BranchSlices {
    /// S (R x R x n_w).
    Dense(Tensor<3>),
    /// The diagonals of S (R x n_w).
    Diagonal(Tensor<2>),
}

/// The policy-level shared factors U, V and the core. Modules hold their own factor P
/// (built with [`ModeApprox::new_factor`]) and call [`ModeApprox::slices`] / [`ModeApprox::branch`].
#[derive(Module, Debug)]
pub struct ModeApprox {
    /// `CP_U.weight` (R x E).
    pub u: Param<Tensor<2>>,
    /// `CP_V.weight` (E x R).
    pub v: Param<Tensor<2>>,
    pub core: Core,
    pub rank: usize,
    /// Number of task slots of the task-specific factors (1 = shared).
    pub task_slots: usize,
    pub active_task: usize,
    /// §7.11: whether per-module factors use the code's xavier-uniform or the paper's Gaussian.
    pub paper_init: bool,
}

impl ModeApprox {
    /// `vb` is the policy-level builder (names `CP_U.weight`, `CP_V.weight`, `CP_C` / `CP_lambda`).
    pub fn new(vb: &VarBuilder, cfg: &ResolvedConfig) -> Self {
        let sw = &cfg.switches;
        let (e, r) = (cfg.size.embed_size, sw.ma_rank);
        let task_slots = if sw.ma_task_specific { cfg.size.n_tasks } else { 1 };
        let paper_init = sw.ma_init == MaInit::Paper;
        let u_init = if paper_init { Init::Normal(1.0 / (e as f64).sqrt()) } else { Init::TorchDefault { fan_in: e } };
        let u = vb.pp("CP_U").param("weight", [r, e], u_init);
        let v = vb.pp("CP_V").param("weight", [e, r], Init::Zeros);
        let core = match sw.ma_form {
            // xavier over (R, R, R): fan_in = fan_out = R * R.
            MaForm::Tucker => {
                Core::Tucker(vb.param("CP_C", [r, r, r], Init::XavierUniform { fan_in: r * r, fan_out: r * r }))
            }
            // "lambda^k (randomly initialized)": U(0, 1), the reference's choice.
            MaForm::Cp if task_slots > 1 => {
                Core::Cp(TaskTensor::PerTask(vb.param("CP_lambda", [task_slots, r], Init::Uniform(0.0, 1.0))))
            }
            MaForm::Cp => Core::Cp(TaskTensor::Shared(vb.param("CP_lambda", [r], Init::Uniform(0.0, 1.0)))),
        };
        ModeApprox { u, v, core, rank: r, task_slots, active_task: 0, paper_init }
    }

    /// A module's mode factor P (R x n_w), with a task axis when task-specific, named `name` under `vb`.
    pub fn new_factor(&self, vb: &VarBuilder, name: &str, n_w: usize) -> TaskTensor<2, 3> {
        let r = self.rank;
        let init = if self.paper_init {
            Init::Normal(1.0 / (r as f64).sqrt())
        } else {
            Init::XavierUniform { fan_in: n_w, fan_out: r }
        };
        if self.task_slots > 1 {
            TaskTensor::PerTask(vb.param(name, [self.task_slots, r, n_w], init))
        } else {
            TaskTensor::Shared(vb.param(name, [r, n_w], init))
        }
    }

    /// Select the task whose Q^k, lambda^k the forward uses (no-op when shared).
    pub fn set_task(&mut self, task: usize) -> Result<(), String> {
        if self.task_slots > 1 {
            if task >= self.task_slots {
                return Err(format!("task {task} outside the {} task-specific factor slots", self.task_slots));
            }
            self.active_task = task;
        }
        Ok(())
    }

    /// Core slices S (R x R x n_w) of one module's factor.
    pub fn slices(&self, factor: &TaskTensor<2, 3>) -> Tensor<3> {
        let p = factor.pick(self.active_task);
        let [r, n_w] = p.dims();
        match &self.core {
            // (C @ P)[i, j, w] = sum_s C[i, j, s] P[s, w]
            Core::Tucker(c) => c.val().reshape([r * r, r]).matmul(p).reshape([r, r, n_w]),
            Core::Cp(lambda) => {
                let weights = lambda.pick(self.active_task).reshape([r, 1]) * p; // (R, n_w)
                let eye: Tensor<2> = Tensor::eye(r, &weights.device());
                eye.reshape([r, r, 1]) * weights.reshape([1, r, n_w])
            }
        }
    }

    /// A module's slices in the form its branches multiply by: the CP core's slices are
    /// diagonal, S_w = diag(λ ∘ P[:, w]), so their product is a per-rank scale (the same values
    /// as the dense product, whose other terms are exact zeros, at R instead of R² products per
    /// token); Tucker's are dense.
    pub fn branch_slices(&self, factor: &TaskTensor<2, 3>) -> BranchSlices {
        match &self.core {
            Core::Tucker(_) => BranchSlices::Dense(self.slices(factor)),
            Core::Cp(lambda) => {
                let p = factor.pick(self.active_task);
                let r = p.dims()[0];
                BranchSlices::Diagonal(lambda.pick(self.active_task).reshape([r, 1]) * p)
            }
        }
    }

    /// The branch V(drop(U(x) · S_w)) of slice w: x · dW_w^T for an E-wide input (Eq. 11).
    pub fn branch<const D: usize>(
        &self,
        x: Tensor<D>,
        slices: &BranchSlices,
        w: usize,
        dropout_p: f64,
        train: bool,
    ) -> Tensor<D> {
        let down = self.down(x);
        let z = match slices {
            BranchSlices::Dense(s) => module::linear(down, Self::slice_w(s, w), None),
            BranchSlices::Diagonal(weights) => {
                let r = weights.dims()[0];
                let mut shape = [1; D];
                shape[D - 1] = r;
                down * weights.clone().narrow(1, w, 1).reshape(shape)
            }
        };
        self.up(crate::model::layers::dropout(z, dropout_p, train))
    }

    /// Slice w of `slices` as an R x R matrix.
    pub fn slice_w(slices: &Tensor<3>, w: usize) -> Tensor<2> {
        let [r, _, _] = slices.dims();
        slices.clone().slice([0..r, 0..r, w..w + 1]).reshape([r, r])
    }

    /// U(x) = x U^T: (..., E) -> (..., R).
    pub fn down<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        crate::model::layers::linear::linear_out_in(x, self.u.val(), None)
    }

    /// V(z) = z V^T: (..., R) -> (..., E).
    pub fn up<const D: usize>(&self, z: Tensor<D>) -> Tensor<D> {
        crate::model::layers::linear::linear_out_in(z, self.v.val(), None)
    }

    /// dW_w^T = U^T S_w V^T for every w: (n_w, E, E) (Eq. 10 slice by slice; the parity check of the factorisation).
    pub fn reconstruct_delta(&self, factor: &TaskTensor<2, 3>) -> Tensor<3> {
        let s = self.slices(factor);
        let n_w = s.dims()[2];
        let (u, v) = (self.u.val(), self.v.val());
        let e = u.dims()[1];
        let per_w: Vec<Tensor<3>> = (0..n_w)
            .map(|w| {
                u.clone().transpose().matmul(Self::slice_w(&s, w)).matmul(v.clone().transpose()).reshape([1, e, e])
            })
            .collect();
        Tensor::cat(per_w, 0)
    }
}
