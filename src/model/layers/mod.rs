//! Shared layers of every policy: dense layers in torch conventions, attention blocks with
//! prefix and mode approximation, temporal encodings and masks, the GMM head, and the ResNet-18
//! image encoder with FiLM and spatial softmax.

pub mod activation;
pub mod attention;
pub mod batch_norm;
pub mod conv;
pub mod decoders;
pub mod gmm;
pub mod linear;
pub mod max_pool;
pub mod perception;
pub mod resnet;
pub mod temporal;

pub use activation::gelu;
pub use attention::{attend, AttentionDims, FeedForward, ModeApproxFeedForward, PromptAttention, SelfAttention};
pub use gmm::{gmm_log_prob, gmm_nll, gmm_sample, logsumexp_last, ActionSampler, GmmHead, GmmParams};
pub use linear::{dropout, LayerNorm, Linear};
pub use resnet::{film, BasicBlock, BatchNorm2d, Conv2d, ResnetEncoder, SpatialProjection, SpatialSoftmax};
pub use temporal::{block_causal_mask, inv_freq, position_encoding, prompt_mask, Mask};
