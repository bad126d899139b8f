//! Per-camera image encoder: ResNet-18 trunk to layer2 with FiLM after each BasicBlock, then the
//! spatial softmax and a Linear to E (paper Sec. III-B; reference_spec.md §2.3; mirrors
//! `reference_py/speci_ref/perception.py`, names as torchvision / the authors' state dict).
//!
//! * Conv2d without bias (torch weight layout `[out, in, kh, kw]`); BatchNorm2d eps 1e-5 on batch
//!   statistics in training (biased variance, as torch normalises) and running statistics in eval.
//! * FiLM: h <- (1 + gamma) h + beta with beta the first C outputs of `lang_projI`, gamma the next C.
//! * Spatial softmax: no temperature; the code's coordinate convention, `pos_x` is the *vertical*
//!   coordinate (see [`spatial_grid`]).

use super::activation::softmax_last;
use super::linear::Linear;
use crate::model::state::{Counter, Init, VarBuilder};
use burn::module::{Module, Param, RunningState};
use burn::tensor::ops::ConvOptions;
use burn::tensor::{activation, Device, Tensor, TensorData};

pub const BATCH_NORM_EPS: f64 = 1e-5;

/// `nn.Conv2d` (square kernel); weight init torchvision's kaiming-normal fan_out (ResNet init).
#[derive(Module, Debug)]
pub struct Conv2d {
    pub weight: Param<Tensor<4>>,
    pub bias: Option<Param<Tensor<1>>>,
    pub stride: usize,
    pub padding: usize,
}

/// Square-kernel geometry of a convolution: (kernel, stride, padding).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConvGeometry {
    pub kernel: usize,
    pub stride: usize,
    pub padding: usize,
}

impl ConvGeometry {
    pub const fn new(kernel: usize, stride: usize, padding: usize) -> Self {
        ConvGeometry { kernel, stride, padding }
    }
}

impl Conv2d {
    pub fn new(vb: &VarBuilder, c_in: usize, c_out: usize, geometry: ConvGeometry, bias: bool, init: Init) -> Self {
        let ConvGeometry { kernel, stride, padding } = geometry;
        let weight = vb.param("weight", [c_out, c_in, kernel, kernel], init);
        let bias = bias.then(|| vb.param("bias", [c_out], Init::TorchDefault { fan_in: c_in * kernel * kernel }));
        Conv2d { weight, bias, stride, padding }
    }

    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let options = ConvOptions::new([self.stride; 2], [self.padding; 2], [1, 1], 1);
        super::conv::conv2d(x, self.weight.val(), self.bias.as_ref().map(|b| b.val()), options)
    }
}

fn resnet_conv(vb: &VarBuilder, c_in: usize, c_out: usize, kernel: usize, stride: usize, padding: usize) -> Conv2d {
    Conv2d::new(
        vb,
        c_in,
        c_out,
        ConvGeometry::new(kernel, stride, padding),
        false,
        Init::KaimingNormalFanOut { fan_out: c_out * kernel * kernel },
    )
}

/// `nn.BatchNorm2d(c)`: affine weight/bias, buffers running_mean / running_var / num_batches_tracked.
///
/// The normalisation itself is one fused op on Flex (`layers::batch_norm`).
/// Training mode normalises with the batch statistics (biased variance) and updates the running
/// statistics as torch does: momentum 0.1 and the *unbiased* batch variance (burn's own
/// `nn::BatchNorm` uses the biased one), and counts the batch in `num_batches_tracked` (torch
/// only reads the count when momentum is None; it is kept so checkpoints match). Eval mode
/// normalises with the running statistics.
#[derive(Module, Debug)]
pub struct BatchNorm2d {
    pub weight: Param<Tensor<1>>,
    pub bias: Param<Tensor<1>>,
    pub running_mean: RunningState<Tensor<1>>,
    pub running_var: RunningState<Tensor<1>>,
    #[module(skip)]
    pub num_batches_tracked: Counter,
}

pub const BATCH_NORM_MOMENTUM: f64 = 0.1;

thread_local! {
    /// Set by [`with_frozen_statistics`].
    static FROZEN_STATISTICS: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Run `f` with every BatchNorm in eval mode even in a training forward (running statistics,
/// no updates) while dropout stays in training mode: PackNet's `observe` puts the BN and LN
/// modules in eval mode (reference_spec.md §4.3, §7.27). Scoped to this thread.
pub fn with_frozen_statistics<R>(f: impl FnOnce() -> R) -> R {
    struct Restore(bool);
    impl Drop for Restore {
        fn drop(&mut self) {
            FROZEN_STATISTICS.with(|c| c.set(self.0));
        }
    }
    let _restore = Restore(FROZEN_STATISTICS.with(|c| c.replace(true)));
    f()
}

impl BatchNorm2d {
    pub fn new(vb: &VarBuilder, c: usize) -> Self {
        let running_mean = vb.running("running_mean", [c], |d| Tensor::zeros([c], d));
        let running_var = vb.running("running_var", [c], |d| Tensor::ones([c], d));
        let num_batches_tracked = vb.counter("num_batches_tracked");
        BatchNorm2d {
            weight: vb.param("weight", [c], Init::Ones),
            bias: vb.param("bias", [c], Init::Zeros),
            running_mean,
            running_var,
            num_batches_tracked,
        }
    }

    pub fn forward(&self, x: Tensor<4>, train: bool) -> Tensor<4> {
        if !train || FROZEN_STATISTICS.with(|f| f.get()) {
            let (mean, var) = (self.running_mean.value_sync(), self.running_var.value_sync());
            return super::batch_norm::batch_norm_eval(
                x,
                self.weight.val(),
                self.bias.val(),
                mean,
                var,
                BATCH_NORM_EPS,
            );
        }
        let [b, _, h, w] = x.dims();
        let count = (b * h * w) as f64;
        let (output, mean, variance) =
            super::batch_norm::batch_norm_train(x, self.weight.val(), self.bias.val(), BATCH_NORM_EPS);
        let unbiased = variance.detach() * (count / (count - 1.0).max(1.0));
        let m = BATCH_NORM_MOMENTUM;
        self.running_mean.update((self.running_mean.value_sync() * (1.0 - m) + mean.detach() * m).detach());
        self.running_var.update((self.running_var.value_sync() * (1.0 - m) + unbiased * m).detach());
        // Flush the update now, so module visitors (checkpoint export) see the current statistics.
        let _ = (self.running_mean.value_sync(), self.running_var.value_sync());
        self.num_batches_tracked.increment();
        output
    }
}

/// torchvision's `BasicBlock` (conv1, bn1, relu, conv2, bn2, optional downsample.{0,1}).
#[derive(Module, Debug)]
pub struct BasicBlock {
    pub conv1: Conv2d,
    pub bn1: BatchNorm2d,
    pub conv2: Conv2d,
    pub bn2: BatchNorm2d,
    pub downsample: Option<(Conv2d, BatchNorm2d)>,
}

impl BasicBlock {
    pub fn new(vb: &VarBuilder, c_in: usize, c_out: usize, stride: usize) -> Self {
        let downsample = (stride != 1 || c_in != c_out).then(|| {
            let ds = vb.pp("downsample");
            (resnet_conv(&ds.pp(0), c_in, c_out, 1, stride, 0), BatchNorm2d::new(&ds.pp(1), c_out))
        });
        BasicBlock {
            conv1: resnet_conv(&vb.pp("conv1"), c_in, c_out, 3, stride, 1),
            bn1: BatchNorm2d::new(&vb.pp("bn1"), c_out),
            conv2: resnet_conv(&vb.pp("conv2"), c_out, c_out, 3, 1, 1),
            bn2: BatchNorm2d::new(&vb.pp("bn2"), c_out),
            downsample,
        }
    }

    pub fn forward(&self, x: Tensor<4>, train: bool) -> Tensor<4> {
        let identity = match &self.downsample {
            Some((conv, bn)) => bn.forward(conv.forward(x.clone()), train),
            None => x.clone(),
        };
        let out = activation::relu(self.bn1.forward(self.conv1.forward(x), train));
        let out = self.bn2.forward(self.conv2.forward(out), train);
        activation::relu(out + identity)
    }
}

/// FiLM (§2.3): beta = proj(lang)[:, :C], gamma = proj(lang)[:, C:]; h <- (1 + gamma) h + beta.
pub fn film(h: Tensor<4>, proj: &Linear, lang: Tensor<2>) -> Tensor<4> {
    let [b, c, _, _] = h.dims();
    let bg = proj.forward(lang);
    let beta = bg.clone().narrow(1, 0, c).reshape([b, c, 1, 1]);
    let gamma = bg.narrow(1, c, c).reshape([b, c, 1, 1]);
    (gamma + 1.0) * h + beta
}

/// The code's keypoint grids for an h x w map, flattened to length h*w:
/// `meshgrid(linspace(-1,1,w), linspace(-1,1,h), indexing="ij")`, so flat index k gives
/// `pos_x[k] = lin_w[k / h]` and `pos_y[k] = lin_h[k % h]`. For a square map, flat position
/// k = row*W + col has pos_x = lin(row): "x" is the vertical coordinate.
pub fn spatial_grid(h: usize, w: usize) -> (Vec<f32>, Vec<f32>) {
    let (lin_w, lin_h) = (linspace(w), linspace(h));
    (0..w * h).map(|k| (lin_w[k / h], lin_h[k % h])).unzip()
}

/// torch.linspace(-1, 1, n) in f32 (torch fills the first half from the start, the second from the end).
fn linspace(n: usize) -> Vec<f32> {
    if n == 1 {
        return vec![-1.0];
    }
    let step = 2.0f32 / (n - 1) as f32;
    let half = n / 2;
    (0..n).map(|i| if i < half { -1.0 + step * i as f32 } else { 1.0 - step * (n - 1 - i) as f32 }).collect()
}

/// Keypoints from a softmax over positions (`SpatialSoftmax`, no temperature): [kx | ky].
#[derive(Module, Debug)]
pub struct SpatialSoftmax {
    /// `_spatial_conv`: 1x1 conv C -> num_kp, applied only when num_kp != C (it always exists in the state dict).
    pub spatial_conv: Conv2d,
    pub pos_x: Tensor<2>,
    pub pos_y: Tensor<2>,
    pub num_kp: usize,
    pub channels: usize,
}

impl SpatialSoftmax {
    pub fn new(vb: &VarBuilder, c: usize, h: usize, w: usize, num_kp: usize) -> Self {
        let (px, py) = spatial_grid(h, w);
        let grid = |v: Vec<f32>| move |d: &Device| Tensor::from_data(TensorData::new(v, [1, h * w]), d);
        SpatialSoftmax {
            spatial_conv: Conv2d::new(
                &vb.pp("_spatial_conv"),
                c,
                num_kp,
                ConvGeometry::new(1, 1, 0),
                true,
                Init::TorchDefault { fan_in: c },
            ),
            pos_x: vb.buffer("pos_x", [1, h * w], grid(px)),
            pos_y: vb.buffer("pos_y", [1, h * w], grid(py)),
            num_kp,
            channels: c,
        }
    }

    /// x (B, C, H, W) -> (B, 2 * num_kp).
    pub fn forward(&self, x: Tensor<4>) -> Tensor<2> {
        let x = if self.num_kp != self.channels { self.spatial_conv.forward(x) } else { x };
        let [b, k, h, w] = x.dims();
        let attention = softmax_last(x.reshape([b * k, h * w]));
        let kx = (self.pos_x.clone() * attention.clone()).sum_dim(1).reshape([b, k]);
        let ky = (self.pos_y.clone() * attention).sum_dim(1).reshape([b, k]);
        Tensor::cat(vec![kx, ky], 1)
    }
}

/// `SpatialProjection`: spatial softmax with out_dim/2 keypoints, then Linear to out_dim.
#[derive(Module, Debug)]
pub struct SpatialProjection {
    pub spatial_softmax: SpatialSoftmax,
    pub projection: Linear,
}

impl SpatialProjection {
    pub fn new(vb: &VarBuilder, c: usize, h: usize, w: usize, out_dim: usize) -> Self {
        SpatialProjection {
            spatial_softmax: SpatialSoftmax::new(&vb.pp("spatial_softmax"), c, h, w, out_dim / 2),
            projection: Linear::new(&vb.pp("projection"), out_dim / 2 * 2, out_dim, true),
        }
    }

    pub fn forward(&self, x: Tensor<4>) -> Tensor<2> {
        self.projection.forward(self.spatial_softmax.forward(x))
    }
}

/// One camera: `resnet18_base` (conv1 7x7/2, bn1, relu, maxpool 3/2), four BasicBlocks with FiLM,
/// spatial projection to `out_dim`.
#[derive(Module, Debug)]
pub struct ResnetEncoder {
    pub conv1: Conv2d,
    pub bn1: BatchNorm2d,
    pub blocks: Vec<BasicBlock>,
    pub lang_proj: Vec<Linear>,
    pub projection_layer: SpatialProjection,
}

impl ResnetEncoder {
    pub fn new(vb: &VarBuilder, image_size: usize, width: usize, text_dim: usize, out_dim: usize) -> Self {
        let (w1, w2) = (width, 2 * width);
        let base = vb.pp("resnet18_base");
        let channels = [(w1, w1, 1), (w1, w1, 1), (w1, w2, 2), (w2, w2, 1)];
        // Built in a fixed order (trunk, blocks, FiLM projections, projection): the seeded init depends on it.
        let conv1 = resnet_conv(&base.pp(0), 3, w1, 7, 2, 3);
        let bn1 = BatchNorm2d::new(&base.pp(1), w1);
        let blocks = channels
            .iter()
            .enumerate()
            .map(|(i, &(ci, co, s))| BasicBlock::new(&vb.pp(format!("block_{}", i + 1)), ci, co, s))
            .collect();
        let lang_proj = channels
            .iter()
            .enumerate()
            .map(|(i, &(_, co, _))| Linear::new(&vb.pp(format!("lang_proj{}", i + 1)), text_dim, 2 * co, true))
            .collect();
        let side = image_size / 8;
        ResnetEncoder {
            conv1,
            bn1,
            blocks,
            lang_proj,
            projection_layer: SpatialProjection::new(&vb.pp("projection_layer"), w2, side, side, out_dim),
        }
    }

    /// Every BatchNorm of the trunk by its state-dict name relative to the encoder.
    pub fn batch_norms(&self) -> Vec<(String, &BatchNorm2d)> {
        let mut out = vec![("resnet18_base.1".to_owned(), &self.bn1)];
        for (j, block) in self.blocks.iter().enumerate() {
            out.push((format!("block_{}.bn1", j + 1), &block.bn1));
            out.push((format!("block_{}.bn2", j + 1), &block.bn2));
            if let Some((_, bn)) = &block.downsample {
                out.push((format!("block_{}.downsample.1", j + 1), bn));
            }
        }
        out
    }

    /// x (B, 3, S, S) in [0, 1], lang (B, text_dim) -> (B, out_dim).
    pub fn forward(&self, x: Tensor<4>, lang: Tensor<2>, train: bool) -> Tensor<2> {
        let h = activation::relu(self.bn1.forward(self.conv1.forward(x), train));
        let mut h = super::max_pool::max_pool2d(h, 3, 2, 1);
        for (block, proj) in self.blocks.iter().zip(&self.lang_proj) {
            h = film(block.forward(h, train), proj, lang.clone());
        }
        self.projection_layer.forward(h)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::state::{HostData, HostTensor};

    /// torch's BatchNorm2d adds 1 to `num_batches_tracked` per training-mode forward and leaves it
    /// alone in eval mode; the exported state dict carries the count as an int64 scalar.
    #[test]
    fn batch_norm_counts_training_batches_like_torch() {
        let device = Device::flex();
        // Draws under the lock: other tests in this binary check seeded draws bit for bit.
        let (bn, table, x) = crate::model::state::with_seed(&device, 3, || {
            let vb = VarBuilder::init(3, &device);
            let bn = BatchNorm2d::new(&vb.pp("bn"), 4);
            let table = vb.finish().unwrap();
            (bn, table, Tensor::<4>::random([2, 4, 3, 3], burn::tensor::Distribution::Default, &device))
        });
        for _ in 0..2 {
            let _ = bn.forward(x.clone(), true);
        }
        let _ = bn.forward(x, false);
        assert_eq!(bn.num_batches_tracked.get(), 2);
        let exported = table.export(&bn);
        assert_eq!(
            exported.tensors["bn.num_batches_tracked"],
            HostTensor { shape: vec![], data: HostData::I64(vec![2]) }
        );
    }
}
