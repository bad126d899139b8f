//! ResNet-RNN baseline (LIBERO's BCRNNPolicy; reference_spec.md §3.2; mirrors
//! `reference_py/speci_ref/policies/resnet_rnn.py`).
//!
//! Per camera a FiLM ResNet encoder to `rnn_image_dim` features, the raw proprio (7 + 2), a Linear
//! of the text embedding to `rnn_lang_dim`; [agentview, eye, joint, gripper, lang] into a 2-layer
//! LSTM from zero state (torch's `nn.LSTM` parameters and gate order i, f, g, o), then the GMM head
//! on every step. At rollout the code restarts the LSTM at every control step and feeds only the
//! current frame (§7.28); with `rnn_stateful_eval` the state is carried over instead.

use crate::config::ResolvedConfig;
use crate::model::layers::perception::{LanguageEncoder, Observation};
use crate::model::layers::{gmm_nll, GmmHead, GmmParams, ResnetEncoder};
use crate::model::speci::ACTION_DIM;
use crate::model::state::{Init, VarBuilder};
use burn::module::{Module, Param};
use burn::tensor::{activation, module, Tensor};

/// One layer of torch's `nn.LSTM` (`weight_ih_l{k}` (4H, in), `weight_hh_l{k}` (4H, H), two biases).
#[derive(Module, Debug)]
pub struct LstmLayer {
    pub weight_ih: Param<Tensor<2>>,
    pub weight_hh: Param<Tensor<2>>,
    pub bias_ih: Param<Tensor<1>>,
    pub bias_hh: Param<Tensor<1>>,
}

/// (h, c) per layer, each (B, H).
pub type LstmState = Vec<(Tensor<2>, Tensor<2>)>;

/// torch's `nn.LSTM(batch_first=True)`, unidirectional, no dropout; init U(-1/sqrt(H), 1/sqrt(H)).
#[derive(Module, Debug)]
pub struct Lstm {
    pub layers: Vec<LstmLayer>,
    pub hidden: usize,
}

impl Lstm {
    pub fn new(vb: &VarBuilder, input: usize, hidden: usize, num_layers: usize) -> Self {
        let init = Init::Uniform(-1.0 / (hidden as f64).sqrt(), 1.0 / (hidden as f64).sqrt());
        let layers = (0..num_layers)
            .map(|k| {
                let d_in = if k == 0 { input } else { hidden };
                LstmLayer {
                    weight_ih: vb.param(&format!("weight_ih_l{k}"), [4 * hidden, d_in], init),
                    weight_hh: vb.param(&format!("weight_hh_l{k}"), [4 * hidden, hidden], init),
                    bias_ih: vb.param(&format!("bias_ih_l{k}"), [4 * hidden], init),
                    bias_hh: vb.param(&format!("bias_hh_l{k}"), [4 * hidden], init),
                }
            })
            .collect();
        Lstm { layers, hidden }
    }

    /// x (B, T, in), optional initial state (zeros otherwise) -> (output of the last layer (B, T, H), final state).
    pub fn forward(&self, x: Tensor<3>, state: Option<LstmState>) -> (Tensor<3>, LstmState) {
        let [b, t, _] = x.dims();
        let zeros = || Tensor::<2>::zeros([b, self.hidden], &x.device());
        let mut state = state.unwrap_or_else(|| self.layers.iter().map(|_| (zeros(), zeros())).collect());
        let mut seq = x;
        for (layer, (h, c)) in self.layers.iter().zip(state.iter_mut()) {
            // The input projection of every step at once; the recurrence step by step.
            let xw = module::linear(seq, layer.weight_ih.val().transpose(), Some(layer.bias_ih.val()));
            let mut outputs = Vec::with_capacity(t);
            for step in 0..t {
                let gates = xw.clone().narrow(1, step, 1).reshape([b, 4 * self.hidden])
                    + module::linear(h.clone(), layer.weight_hh.val().transpose(), Some(layer.bias_hh.val()));
                let chunk = |i: usize| gates.clone().narrow(1, i * self.hidden, self.hidden);
                let (i, f, g, o) = (
                    activation::sigmoid(chunk(0)),
                    activation::sigmoid(chunk(1)),
                    chunk(2).tanh(),
                    activation::sigmoid(chunk(3)),
                );
                *c = f * c.clone() + i * g;
                *h = o * c.clone().tanh();
                outputs.push(h.clone().reshape([b, 1, self.hidden]));
            }
            seq = Tensor::cat(outputs, 1);
        }
        (seq, state)
    }
}

#[derive(Module, Debug)]
pub struct ResnetRnnPolicy {
    pub encoders: Vec<ResnetEncoder>,
    pub language_encoder: LanguageEncoder,
    pub rnn: Lstm,
    pub policy_head: GmmHead,
    pub stateful_eval: bool,
}

#[derive(Debug, Clone)]
pub struct ResnetRnnForward {
    /// Per camera (B*T, rnn_image_dim).
    pub cameras: Vec<Tensor<2>>,
    /// (B, rnn_lang_dim).
    pub language: Tensor<2>,
    /// LSTM output (B, T, H).
    pub rnn: Tensor<3>,
    pub head: GmmParams<3, 4>,
}

impl ResnetRnnPolicy {
    pub fn new(vb: &VarBuilder, cfg: &ResolvedConfig) -> Self {
        let s = &cfg.size;
        let encoders = (0..2)
            .map(|i| {
                ResnetEncoder::new(&vb.pp("encoders").pp(i), s.image_size, s.resnet_width, s.text_dim, s.rnn_image_dim)
            })
            .collect();
        let rnn_in = 2 * s.rnn_image_dim + 9 + s.rnn_lang_dim;
        ResnetRnnPolicy {
            encoders,
            language_encoder: LanguageEncoder::new(&vb.pp("language_encoder"), s.text_dim, s.rnn_lang_dim),
            rnn: Lstm::new(&vb.pp("rnn"), rnn_in, s.rnn_hidden, s.rnn_layers),
            policy_head: GmmHead::new(
                &vb.pp("policy_head"),
                s.rnn_hidden,
                ACTION_DIM,
                s.gmm_hidden,
                s.gmm_layers,
                s.gmm_modes,
                s.gmm_min_std,
            ),
            stateful_eval: cfg.switches.rnn_stateful_eval,
        }
    }

    /// The LSTM input (B, T, 2 * image_dim + 9 + lang_dim), with the camera and language outputs.
    fn features(&self, obs: &Observation, task_emb: Tensor<2>, train: bool) -> (Tensor<3>, Vec<Tensor<2>>, Tensor<2>) {
        let [b, t, _] = obs.joint_states.dims();
        let text_dim = task_emb.dims()[1];
        let film_lang = task_emb.clone().reshape([b, 1, text_dim]).expand([b, t, text_dim]).reshape([b * t, text_dim]);
        let cameras: Vec<Tensor<2>> = self
            .encoders
            .iter()
            .zip([&obs.agentview, &obs.eye_in_hand])
            .map(|(enc, x)| {
                let [_, _, c, h, w] = x.dims();
                enc.forward(x.clone().reshape([b * t, c, h, w]), film_lang.clone(), train)
            })
            .collect();
        let language = self.language_encoder.forward(task_emb);
        let l = language.dims()[1];
        let mut parts: Vec<Tensor<3>> = cameras.iter().map(|y| y.clone().reshape([b, t, y.dims()[1]])).collect();
        parts.push(obs.joint_states.clone());
        parts.push(obs.gripper_states.clone());
        parts.push(language.clone().reshape([b, 1, l]).expand([b, t, l]));
        (Tensor::cat(parts, 2), cameras, language)
    }

    /// Training forward over a window: the LSTM from zero state, the head on every step.
    pub fn forward(&self, obs: &Observation, task_emb: Tensor<2>, train: bool) -> ResnetRnnForward {
        let (x, cameras, language) = self.features(obs, task_emb, train);
        let (rnn, _) = self.rnn.forward(x, None);
        ResnetRnnForward { cameras, language, head: self.policy_head.forward(rnn.clone()), rnn }
    }

    pub fn loss(&self, out: &ResnetRnnForward, actions: Tensor<3>) -> Tensor<1> {
        gmm_nll(&out.head, actions)
    }

    /// One eval-mode control step (B, 1, ...). `state` is carried only with `rnn_stateful_eval`;
    /// the code restarts from zero at every step.
    pub fn step(&self, state: &mut Option<LstmState>, obs: &Observation, task_emb: Tensor<2>) -> GmmParams<2, 3> {
        let (x, _, _) = self.features(obs, task_emb, false);
        let init = if self.stateful_eval { state.take() } else { None };
        let (out, new_state) = self.rnn.forward(x, init);
        if self.stateful_eval {
            *state = Some(new_state);
        }
        crate::model::resnet_t::last_step_head(&self.policy_head, out)
    }
}
