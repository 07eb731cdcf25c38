//! The shuffled-label classifier on burn: the network of a [`ClassifierNet`] (its structure
//! and its flat parameter layout) written with burn's tensor ops (`conv2d`, `max_pool2d`,
//! matmuls, GroupNorm and LayerNorm from means and variances), so it runs on any backend,
//! the GPUs included, and autodiff gives its gradients.
//!
//! The parameters enter as one flat tensor, each parameter a slice of it reshaped, so the
//! gradient comes back as one flat vector in the fast path's layout and checkpoints and
//! optimizers do not depend on the engine. Conv weights are stored patch-major
//! (`[9·c_in, c_out]`, rows (row offset, column offset, input channel)); they are viewed as
//! burn's `[c_out, c_in, 3, 3]` by a reshape and a permutation. Being written independently of
//! the fast path, it is also that path's oracle (the tests hold the two equal).

use burn::tensor::activation::relu;
use burn::tensor::module::{conv2d, max_pool2d};
use burn::tensor::ops::{ConvOptions, MaxPoolOptions};
use burn::tensor::{Device, Tensor, TensorData};

use super::{ClassifierNet, GroupNorm};
use crate::layers::dense::Dense;
use crate::layers::norm::{GN_EPS, LN_EPS};

/// A [`ClassifierNet`] computed by burn on `device`.
#[derive(Debug, Clone)]
pub struct BurnClassifier {
    net: ClassifierNet,
    /// With autodiff on (training forwards); evaluation runs on its inner device.
    device: Device,
}

/// What one forward gives.
pub(crate) struct BurnOutputs {
    /// `[batch, classes]`.
    pub(crate) logits: Tensor<2>,
    /// `[batch, D]`, the trunk output after its last LayerNorm and ReLU.
    pub(crate) embedding: Tensor<2>,
    /// Each conv's post-ReLU output (before its pool), `[batch·H·W, channels]`.
    pub(crate) conv: Vec<Tensor<2>>,
    /// Each trunk layer's output, `[batch, width]` (the last is the embedding).
    pub(crate) trunk: Vec<Tensor<2>>,
}

impl BurnClassifier {
    /// The network `net` on `device`, which must have autodiff on.
    pub fn new(net: ClassifierNet, device: &Device) -> Self {
        Self {
            net,
            device: device.clone(),
        }
    }

    /// The network's structure.
    pub fn net(&self) -> &ClassifierNet {
        &self.net
    }

    /// The training device (autodiff on).
    pub(crate) fn device(&self) -> &Device {
        &self.device
    }

    /// The flat parameters as a tensor on `device` (tracked for gradients on an autodiff
    /// device).
    pub(crate) fn params_tensor(&self, params: &[f32], device: &Device) -> Tensor<1> {
        let p = Tensor::<1>::from_data(TensorData::new(params.to_vec(), [params.len()]), device);
        if device.is_autodiff() {
            p.require_grad()
        } else {
            p
        }
    }

    /// Forward of `batch` HWC `images` with the flat parameters `p`; `mask` is a
    /// [`ClassifierNet::dropout_mask`] of the batch (training) or empty (evaluation).
    pub(crate) fn run(
        &self,
        p: &Tensor<1>,
        images: &[f32],
        batch: usize,
        mask: &[f32],
        device: &Device,
    ) -> BurnOutputs {
        let net = &self.net;
        let shape = net.shape();
        let slice = |offset: usize, len: usize| p.clone().narrow(0, offset, len);
        let vector = |offset: usize, len: usize| slice(offset, len).reshape([1, len]);
        let mut x = Tensor::<4>::from_data(
            TensorData::new(
                images.to_vec(),
                [batch, shape.height, shape.width, shape.channels],
            ),
            device,
        )
        .permute([0, 3, 1, 2]);
        let mut conv = Vec::with_capacity(net.convs.len());
        for stage in &net.convs {
            let Dense { w, b, d_in, d_out } = stage.block.dense;
            let c_in = d_in / 9;
            let weight = slice(w, d_in * d_out)
                .reshape([3, 3, c_in, d_out])
                .permute([3, 2, 0, 1]);
            let bias = slice(b, d_out);
            x = relu(conv2d(
                x,
                weight,
                Some(bias),
                ConvOptions::new([1, 1], [1, 1], [1, 1], 1),
            ));
            let [_, c, h, wd] = x.dims();
            conv.push(x.clone().permute([0, 2, 3, 1]).reshape([batch * h * wd, c]));
            if stage.pool {
                x = max_pool2d(x, MaxPoolOptions::new([2, 2]));
            }
            if let Some(GroupNorm {
                gamma,
                beta,
                groups,
            }) = stage.norm
            {
                let [_, c, h, wd] = x.dims();
                let grouped = x.reshape([batch, groups, c / groups * h * wd]);
                let centred = grouped.clone() - grouped.mean_dim(2);
                let var = centred.clone().square().mean_dim(2);
                let xhat = (centred / (var + GN_EPS as f32).sqrt()).reshape([batch, c, h, wd]);
                x = xhat * slice(gamma, c).reshape([1, c, 1, 1])
                    + slice(beta, c).reshape([1, c, 1, 1]);
            }
            if let (Some(at), false) = (stage.dropout, mask.is_empty()) {
                let per_image = mask.len() / batch.max(1);
                let site: Vec<f32> = mask
                    .chunks_exact(per_image)
                    .flat_map(|m| m[at..at + d_out].iter().copied())
                    .collect();
                x = x * Tensor::<4>::from_data(TensorData::new(site, [batch, d_out, 1, 1]), device);
            }
        }
        let [_, c, h, wd] = x.dims();
        let mut z = x.permute([0, 2, 3, 1]).reshape([batch, h * wd * c]);
        let mut trunk = Vec::with_capacity(net.trunk.len());
        for block in &net.trunk {
            let Dense { w, b, d_in, d_out } = block.dense;
            let y = z.matmul(slice(w, d_in * d_out).reshape([d_in, d_out])) + vector(b, d_out);
            let norm = block.norm.expect("every trunk layer has its LayerNorm");
            let centred = y.clone() - y.mean_dim(1);
            let var = centred.clone().square().mean_dim(1);
            let xhat = centred / (var + LN_EPS).sqrt();
            z = relu(xhat * vector(norm.gamma, d_out) + vector(norm.beta, d_out));
            trunk.push(z.clone());
        }
        let Dense { w, b, d_in, d_out } = net.head;
        let logits = z
            .clone()
            .matmul(slice(w, d_in * d_out).reshape([d_in, d_out]))
            + vector(b, d_out);
        BurnOutputs {
            logits,
            embedding: z,
            conv,
            trunk,
        }
    }
}
