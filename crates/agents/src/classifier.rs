//! The image classifier of the shuffled-label study (SPEC §6), forward and backward by hand.
//!
//! Structure: 3×3 SAME convolutions with ReLU, a 2×2 max-pool after every second one,
//! Dropout2d on the last feature map (training only), then the MLP trunk whose every layer is
//! Linear → LayerNorm → ReLU, and a Linear head to the class logits. The embedding the
//! regularizer sees is the trunk output after its last LayerNorm and ReLU (SPEC §1), which the
//! head reads directly.
//!
//! Why by hand: the same reason as [`crate::host_net`] — on a CPU, burn-flex spends most of a
//! step of a network this small outside the arithmetic. Here a convolution is a matmul of
//! host-cut 3×3 patches (`[B·H·W, 9·C_in] × [9·C_in, C_out]`), so all the work is in faer's
//! matmuls. A test holds logits and every gradient to burn's autodiff (`conv2d`,
//! `max_pool2d`, `layer_norm`) on the same parameters.
//!
//! Images are HWC (`[batch, height, width, channels]`). Parameters live in one flat `f32`
//! vector (see [`ClassifierNet::slots`] for the layout) so [`crate::optim`] updates them.
//! Initialisation is PyTorch's default for `Conv2d`/`Linear` (weights and biases uniform in
//! ±1/√fan_in) and LayerNorm's (γ = 1, β = 0), as the reference PyTorch study uses.

use rand::{Rng, RngExt};
use serde::{Deserialize, Serialize};

use crate::encoders::unfold_3x3_into;
use crate::host_ops::{layer_norm_input_grad, layer_norm_stats, mm, mm_a_bt, mm_at_b, sized};

/// The classifier's sizes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ClassifierConfig {
    /// Output channels of each 3×3 convolution; a 2×2 max-pool follows every second one.
    pub conv_channels: Vec<usize>,
    /// Linear → LayerNorm → ReLU layers of the trunk.
    pub trunk_layers: usize,
    /// Width of each trunk layer, i.e. the embedding dimension D.
    pub trunk_width: usize,
    /// Dropout2d probability on the last conv feature map while training (0 = off).
    pub dropout: f64,
}

impl Default for ClassifierConfig {
    /// SPEC §6's sizes: convs 32, 64, 64, 128, 128, 128, Dropout2d 0.2, a 2 × 512 trunk.
    fn default() -> Self {
        Self {
            conv_channels: vec![32, 64, 64, 128, 128, 128],
            trunk_layers: 2,
            trunk_width: 512,
            dropout: 0.2,
        }
    }
}

/// Height, width and channels of the input images.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ImageShape {
    pub height: usize,
    pub width: usize,
    pub channels: usize,
}

impl ImageShape {
    /// Values per image.
    pub fn len(&self) -> usize {
        self.height * self.width * self.channels
    }

    /// Whether an image has no values.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// One parameter tensor's place in the flat vector.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Slot {
    /// E.g. `conv.2.weight`, `trunk.0.gamma`, `head.bias`.
    pub name: String,
    /// Index of its first value.
    pub offset: usize,
    /// Number of values.
    pub len: usize,
    /// Inputs of the layer it belongs to (for the initialisation bound); 0 for LayerNorm.
    fan_in: usize,
    /// What it starts at.
    init: Init,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Init {
    Uniform,
    One,
    Zero,
}

#[derive(Debug, Clone, Copy)]
struct Conv {
    /// `[9·c_in, c_out]`, rows ordered (row offset, column offset, input channel).
    w: usize,
    b: usize,
    c_in: usize,
    c_out: usize,
    /// Input (= output) spatial size.
    h: usize,
    wd: usize,
    pool: bool,
}

#[derive(Debug, Clone, Copy)]
struct Dense {
    /// `[d_in, d_out]`.
    w: usize,
    b: usize,
    d_in: usize,
    d_out: usize,
}

#[derive(Debug, Clone, Copy)]
struct TrunkLayer {
    dense: Dense,
    gamma: usize,
    beta: usize,
}

/// The network's structure: offsets into the flat parameter vector and the sizes of every
/// stage. It holds no parameters itself.
#[derive(Debug, Clone)]
pub struct ClassifierNet {
    shape: ImageShape,
    convs: Vec<Conv>,
    trunk: Vec<TrunkLayer>,
    head: Dense,
    classes: usize,
    dropout: f32,
    /// The last conv feature map: `(height, width, channels)`.
    feature_map: (usize, usize, usize),
    slots: Vec<Slot>,
}

/// Why a configuration cannot be built.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("invalid classifier: {0}")]
pub struct ClassifierError(pub String);

#[derive(Debug, Clone, Default)]
struct ConvCache {
    /// 3×3 patches of the input, `[B·H·W, 9·c_in]`.
    patches: Vec<f32>,
    /// Post-ReLU output, `[B, H, W, c_out]`.
    act: Vec<f32>,
    /// After the max-pool (empty without one), `[B, H/2, W/2, c_out]`.
    pooled: Vec<f32>,
    /// Index into `act` of each pooled value.
    argmax: Vec<u32>,
}

#[derive(Debug, Clone, Default)]
struct TrunkCache {
    xhat: Vec<f32>,
    inv_std: Vec<f32>,
    /// Post-ReLU output.
    out: Vec<f32>,
}

/// One forward pass and what backward needs of it. Keep one and pass it again: its buffers
/// are reused.
#[derive(Debug, Clone, Default)]
pub struct ClassifierForward {
    /// `[batch, classes]`.
    pub logits: Vec<f32>,
    batch: usize,
    convs: Vec<ConvCache>,
    /// Dropout2d multipliers per (image, channel) of the last feature map, empty when off.
    mask: Vec<f32>,
    /// The trunk's input: the flattened (and dropped-out) last feature map.
    flat: Vec<f32>,
    trunk: Vec<TrunkCache>,
    grad_a: Vec<f32>,
    grad_b: Vec<f32>,
}

impl ClassifierForward {
    /// The embedding, `[batch, trunk_width]`: the trunk output after LayerNorm and ReLU.
    pub fn embedding(&self) -> &[f32] {
        &self.trunk.last().expect("a forward pass").out
    }

    /// Post-ReLU activations of conv layer `i`, `[batch·H·W, channels]`.
    pub fn conv_activations(&self, i: usize) -> &[f32] {
        &self.convs[i].act
    }

    /// Post-ReLU activations of trunk layer `i`, `[batch, width]`.
    pub fn trunk_activations(&self, i: usize) -> &[f32] {
        &self.trunk[i].out
    }
}

impl ClassifierNet {
    /// The network for `classes`-way classification of `shape` images.
    pub fn new(
        config: &ClassifierConfig,
        shape: ImageShape,
        classes: usize,
    ) -> Result<Self, ClassifierError> {
        let bad = |m: String| Err(ClassifierError(m));
        if shape.is_empty() {
            return bad("images have no pixels".into());
        }
        if classes < 2 {
            return bad(format!("{classes} classes: need at least 2"));
        }
        if config.trunk_layers == 0 || config.trunk_width == 0 {
            return bad("the trunk needs at least one layer of width ≥ 1".into());
        }
        if config.conv_channels.contains(&0) {
            return bad("every conv needs at least one channel".into());
        }
        if !(0.0..1.0).contains(&config.dropout) {
            return bad(format!("dropout {} is not in [0, 1)", config.dropout));
        }
        let mut slots = Vec::new();
        let mut next = 0usize;
        let mut add = |name: String, len: usize, fan_in: usize, init: Init| {
            slots.push(Slot {
                name,
                offset: next,
                len,
                fan_in,
                init,
            });
            next += len;
            next - len
        };
        let (mut h, mut wd, mut c) = (shape.height, shape.width, shape.channels);
        let mut convs = Vec::new();
        for (i, &c_out) in config.conv_channels.iter().enumerate() {
            let fan_in = 9 * c;
            let pool = i % 2 == 1;
            if pool && (h < 2 || wd < 2) {
                return bad(format!(
                    "conv {i}: a {h}×{wd} map is too small for a 2×2 max-pool; use fewer convs"
                ));
            }
            let w = add(
                format!("conv.{i}.weight"),
                fan_in * c_out,
                fan_in,
                Init::Uniform,
            );
            let b = add(format!("conv.{i}.bias"), c_out, fan_in, Init::Uniform);
            convs.push(Conv {
                w,
                b,
                c_in: c,
                c_out,
                h,
                wd,
                pool,
            });
            c = c_out;
            if pool {
                h /= 2;
                wd /= 2;
            }
        }
        let mut d_in = h * wd * c;
        let mut trunk = Vec::new();
        for i in 0..config.trunk_layers {
            let d_out = config.trunk_width;
            let w = add(
                format!("trunk.{i}.weight"),
                d_in * d_out,
                d_in,
                Init::Uniform,
            );
            let b = add(format!("trunk.{i}.bias"), d_out, d_in, Init::Uniform);
            let gamma = add(format!("trunk.{i}.gamma"), d_out, 0, Init::One);
            let beta = add(format!("trunk.{i}.beta"), d_out, 0, Init::Zero);
            trunk.push(TrunkLayer {
                dense: Dense { w, b, d_in, d_out },
                gamma,
                beta,
            });
            d_in = d_out;
        }
        let w = add("head.weight".into(), d_in * classes, d_in, Init::Uniform);
        let b = add("head.bias".into(), classes, d_in, Init::Uniform);
        let head = Dense {
            w,
            b,
            d_in,
            d_out: classes,
        };
        Ok(Self {
            shape,
            convs,
            trunk,
            head,
            classes,
            dropout: config.dropout as f32,
            feature_map: (h, wd, c),
            slots,
        })
    }

    /// Every parameter tensor's name and place in the flat vector.
    pub fn slots(&self) -> &[Slot] {
        &self.slots
    }

    /// Number of parameters.
    pub fn param_count(&self) -> usize {
        self.slots.last().map(|s| s.offset + s.len).unwrap_or(0)
    }

    /// Number of classes.
    pub fn classes(&self) -> usize {
        self.classes
    }

    /// The embedding dimension D.
    pub fn embedding_dim(&self) -> usize {
        self.head.d_in
    }

    /// Channels of each conv layer (for per-channel dormancy).
    pub fn conv_channels(&self) -> Vec<usize> {
        self.convs.iter().map(|c| c.c_out).collect()
    }

    /// Width of each trunk layer.
    pub fn trunk_widths(&self) -> Vec<usize> {
        self.trunk.iter().map(|t| t.dense.d_out).collect()
    }

    /// The input image shape.
    pub fn shape(&self) -> ImageShape {
        self.shape
    }

    /// Fresh parameters (PyTorch's default initialisation) from `rng`.
    pub fn init(&self, rng: &mut impl Rng) -> Vec<f32> {
        let mut p = vec![0.0f32; self.param_count()];
        for s in &self.slots {
            let dst = &mut p[s.offset..s.offset + s.len];
            match s.init {
                Init::Uniform => {
                    let bound = 1.0 / (s.fan_in as f32).sqrt();
                    dst.iter_mut()
                        .for_each(|v| *v = rng.random_range(-bound..bound));
                }
                Init::One => dst.fill(1.0),
                Init::Zero => dst.fill(0.0),
            }
        }
        p
    }

    /// Dropout2d multipliers for a training batch: per (image, channel) of the last feature
    /// map, 0 with the dropout probability and 1/(1 − p) otherwise. Empty when dropout is off
    /// or there are no convs.
    pub fn dropout_mask(&self, batch: usize, rng: &mut impl Rng) -> Vec<f32> {
        if self.dropout == 0.0 || self.convs.is_empty() {
            return Vec::new();
        }
        let keep = 1.0 / (1.0 - self.dropout);
        (0..batch * self.feature_map.2)
            .map(|_| {
                if rng.random::<f32>() < self.dropout {
                    0.0
                } else {
                    keep
                }
            })
            .collect()
    }

    /// Forward pass of `batch` HWC images into `f`. `mask` is a [`Self::dropout_mask`] of
    /// the same batch while training, or empty (evaluation).
    pub fn forward_into(
        &self,
        params: &[f32],
        images: &[f32],
        batch: usize,
        mask: &[f32],
        f: &mut ClassifierForward,
    ) {
        assert_eq!(images.len(), batch * self.shape.len(), "image batch size");
        assert_eq!(params.len(), self.param_count(), "parameter count");
        f.batch = batch;
        f.convs
            .resize_with(self.convs.len(), ClassifierForward::default_conv);
        f.trunk.resize_with(self.trunk.len(), TrunkCache::default);
        for (i, conv) in self.convs.iter().enumerate() {
            let (before, rest) = f.convs.split_at_mut(i);
            let cache = &mut rest[0];
            let input: &[f32] = match before.last() {
                None => images,
                Some(prev) if !prev.pooled.is_empty() => &prev.pooled,
                Some(prev) => &prev.act,
            };
            let rows = batch * conv.h * conv.wd;
            sized(&mut cache.patches, rows * 9 * conv.c_in);
            unfold_3x3_into(input, batch, conv.h, conv.wd, conv.c_in, &mut cache.patches);
            sized(&mut cache.act, rows * conv.c_out);
            mm(
                &mut cache.act,
                &cache.patches,
                &params[conv.w..conv.w + 9 * conv.c_in * conv.c_out],
                rows,
                9 * conv.c_in,
                conv.c_out,
            );
            let bias = &params[conv.b..conv.b + conv.c_out];
            for row in cache.act.chunks_exact_mut(conv.c_out) {
                row.iter_mut()
                    .zip(bias)
                    .for_each(|(v, b)| *v = (*v + b).max(0.0));
            }
            if conv.pool {
                max_pool_2x2(
                    &cache.act,
                    batch,
                    conv.h,
                    conv.wd,
                    conv.c_out,
                    &mut cache.pooled,
                    &mut cache.argmax,
                );
            } else {
                cache.pooled.clear();
                cache.argmax.clear();
            }
        }
        // The trunk's input: the last feature map (or the images), dropped out per channel.
        let source: &[f32] = match f.convs.last() {
            None => images,
            Some(last) if !last.pooled.is_empty() => &last.pooled,
            Some(last) => &last.act,
        };
        f.flat.clear();
        f.flat.extend_from_slice(source);
        f.mask.clear();
        if !mask.is_empty() {
            let c = self.feature_map.2;
            assert_eq!(mask.len(), batch * c, "dropout mask size");
            f.mask.extend_from_slice(mask);
            let per_image = f.flat.len() / batch;
            for (img, m) in f.flat.chunks_exact_mut(per_image).zip(mask.chunks_exact(c)) {
                for px in img.chunks_exact_mut(c) {
                    px.iter_mut().zip(m).for_each(|(v, k)| *v *= k);
                }
            }
        }
        for (i, layer) in self.trunk.iter().enumerate() {
            let (before, rest) = f.trunk.split_at_mut(i);
            let cache = &mut rest[0];
            let x: &[f32] = before.last().map(|p| p.out.as_slice()).unwrap_or(&f.flat);
            layer_norm_relu_forward(params, layer, x, batch, cache);
        }
        let z = &f.trunk.last().expect("at least one trunk layer").out;
        let hd = self.head;
        sized(&mut f.logits, batch * hd.d_out);
        mm(
            &mut f.logits,
            z,
            &params[hd.w..hd.w + hd.d_in * hd.d_out],
            batch,
            hd.d_in,
            hd.d_out,
        );
        let bias = &params[hd.b..hd.b + hd.d_out];
        for row in f.logits.chunks_exact_mut(hd.d_out) {
            row.iter_mut().zip(bias).for_each(|(v, b)| *v += b);
        }
    }

    /// Gradients of a loss with `dlogits = ∂L/∂logits` and `dembedding = ∂L/∂z` (the
    /// regularizer's, added where the embedding is read), written into `grads` (zeroed
    /// first). `f` is the forward pass of the same batch.
    pub fn backward(
        &self,
        params: &[f32],
        f: &mut ClassifierForward,
        dlogits: &[f32],
        dembedding: Option<&[f32]>,
        grads: &mut [f32],
    ) {
        grads.iter_mut().for_each(|g| *g = 0.0);
        let batch = f.batch;
        let hd = self.head;
        let z = &f.trunk.last().expect("a forward pass").out;
        mm_at_b(
            &mut grads[hd.w..hd.w + hd.d_in * hd.d_out],
            z,
            dlogits,
            batch,
            hd.d_in,
            hd.d_out,
        );
        add_row_sums(&mut grads[hd.b..hd.b + hd.d_out], dlogits);
        let mut dx = std::mem::take(&mut f.grad_a);
        let mut spare = std::mem::take(&mut f.grad_b);
        sized(&mut dx, batch * hd.d_in);
        mm_a_bt(
            &mut dx,
            dlogits,
            &params[hd.w..hd.w + hd.d_in * hd.d_out],
            batch,
            hd.d_out,
            hd.d_in,
        );
        if let Some(dz) = dembedding {
            assert_eq!(dz.len(), dx.len(), "embedding gradient size");
            dx.iter_mut().zip(dz).for_each(|(g, d)| *g += d);
        }
        for (i, layer) in self.trunk.iter().enumerate().rev() {
            let x: &[f32] = if i == 0 { &f.flat } else { &f.trunk[i - 1].out };
            layer_norm_relu_backward(params, layer, x, batch, &f.trunk[i], &mut dx, grads);
            if i == 0 && self.convs.is_empty() {
                break;
            }
            let d = layer.dense;
            sized(&mut spare, batch * d.d_in);
            mm_a_bt(
                &mut spare,
                &dx,
                &params[d.w..d.w + d.d_in * d.d_out],
                batch,
                d.d_out,
                d.d_in,
            );
            std::mem::swap(&mut dx, &mut spare);
        }
        if self.convs.is_empty() {
            f.grad_a = dx;
            f.grad_b = spare;
            return;
        }
        // dx is now ∂L/∂flat; undo the dropout.
        if !f.mask.is_empty() {
            let c = self.feature_map.2;
            let per_image = dx.len() / batch;
            for (img, m) in dx.chunks_exact_mut(per_image).zip(f.mask.chunks_exact(c)) {
                for px in img.chunks_exact_mut(c) {
                    px.iter_mut().zip(m).for_each(|(v, k)| *v *= k);
                }
            }
        }
        for (i, conv) in self.convs.iter().enumerate().rev() {
            let cache = &f.convs[i];
            let rows = batch * conv.h * conv.wd;
            // dx is ∂L/∂(this layer's output): pooled or not. Bring it to `act`'s shape.
            if conv.pool {
                sized(&mut spare, rows * conv.c_out);
                spare.iter_mut().for_each(|v| *v = 0.0);
                for (&g, &at) in dx.iter().zip(&cache.argmax) {
                    spare[at as usize] += g;
                }
                std::mem::swap(&mut dx, &mut spare);
            }
            for (g, a) in dx.iter_mut().zip(&cache.act) {
                if *a <= 0.0 {
                    *g = 0.0;
                }
            }
            let k = 9 * conv.c_in;
            mm_at_b(
                &mut grads[conv.w..conv.w + k * conv.c_out],
                &cache.patches,
                &dx,
                rows,
                k,
                conv.c_out,
            );
            add_row_sums(&mut grads[conv.b..conv.b + conv.c_out], &dx);
            if i == 0 {
                break;
            }
            // ∂L/∂patches, then fold the patches back onto the input map.
            sized(&mut spare, rows * k);
            mm_a_bt(
                &mut spare,
                &dx,
                &params[conv.w..conv.w + k * conv.c_out],
                rows,
                conv.c_out,
                k,
            );
            sized(&mut dx, rows * conv.c_in);
            fold_3x3(&spare, batch, conv.h, conv.wd, conv.c_in, &mut dx);
        }
        f.grad_a = dx;
        f.grad_b = spare;
    }
}

impl ClassifierForward {
    fn default_conv() -> ConvCache {
        ConvCache::default()
    }
}

/// `out[j] += Σ_rows m[row, j]`.
fn add_row_sums(out: &mut [f32], m: &[f32]) {
    for row in m.chunks_exact(out.len()) {
        out.iter_mut().zip(row).for_each(|(o, v)| *o += v);
    }
}

/// Linear → LayerNorm → ReLU of `batch` rows of `x`.
fn layer_norm_relu_forward(
    params: &[f32],
    layer: &TrunkLayer,
    x: &[f32],
    batch: usize,
    c: &mut TrunkCache,
) {
    let d = layer.dense;
    sized(&mut c.xhat, batch * d.d_out);
    sized(&mut c.out, batch * d.d_out);
    sized(&mut c.inv_std, batch);
    mm(
        &mut c.xhat,
        x,
        &params[d.w..d.w + d.d_in * d.d_out],
        batch,
        d.d_in,
        d.d_out,
    );
    let bias = &params[d.b..d.b + d.d_out];
    let gamma = &params[layer.gamma..layer.gamma + d.d_out];
    let beta = &params[layer.beta..layer.beta + d.d_out];
    for ((y, o), is_out) in c
        .xhat
        .chunks_exact_mut(d.d_out)
        .zip(c.out.chunks_exact_mut(d.d_out))
        .zip(c.inv_std.iter_mut())
    {
        y.iter_mut().zip(bias).for_each(|(v, b)| *v += b);
        let (mean, is) = layer_norm_stats(y);
        *is_out = is;
        for ((v, o), (g, b)) in y.iter_mut().zip(o.iter_mut()).zip(gamma.iter().zip(beta)) {
            *v = (*v - mean) * is;
            *o = (g * *v + b).max(0.0);
        }
    }
}

/// Backward of [`layer_norm_relu_forward`]: `dy` is ∂L/∂out on entry and ∂L/∂(pre-norm) on
/// exit; the layer's weight, bias, γ and β gradients are added to `grads`.
fn layer_norm_relu_backward(
    params: &[f32],
    layer: &TrunkLayer,
    x: &[f32],
    batch: usize,
    c: &TrunkCache,
    dy: &mut [f32],
    grads: &mut [f32],
) {
    let d = layer.dense;
    let n = d.d_out;
    let gamma = &params[layer.gamma..layer.gamma + n];
    for (((drow, orow), xh), &is) in dy
        .chunks_exact_mut(n)
        .zip(c.out.chunks_exact(n))
        .zip(c.xhat.chunks_exact(n))
        .zip(&c.inv_std)
    {
        for j in 0..n {
            if orow[j] <= 0.0 {
                drow[j] = 0.0;
            }
            grads[layer.gamma + j] += drow[j] * xh[j];
            grads[layer.beta + j] += drow[j];
            drow[j] *= gamma[j];
        }
        layer_norm_input_grad(drow, xh, is);
    }
    mm_at_b(&mut grads[d.w..d.w + d.d_in * n], x, dy, batch, d.d_in, n);
    add_row_sums(&mut grads[d.b..d.b + n], dy);
}

/// 2×2 max-pool with stride 2 of HWC maps (odd edges dropped, as PyTorch's floor mode),
/// recording where each maximum came from (the first of equal values).
fn max_pool_2x2(
    x: &[f32],
    batch: usize,
    h: usize,
    w: usize,
    c: usize,
    out: &mut Vec<f32>,
    argmax: &mut Vec<u32>,
) {
    let (ho, wo) = (h / 2, w / 2);
    out.clear();
    argmax.clear();
    out.reserve(batch * ho * wo * c);
    argmax.reserve(batch * ho * wo * c);
    for b in 0..batch {
        for y in 0..ho {
            for xx in 0..wo {
                for ch in 0..c {
                    let mut best = f32::NEG_INFINITY;
                    let mut at = 0usize;
                    for (dy, dx) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
                        let i = ((b * h + 2 * y + dy) * w + 2 * xx + dx) * c + ch;
                        if x[i] > best {
                            best = x[i];
                            at = i;
                        }
                    }
                    out.push(best);
                    argmax.push(at as u32);
                }
            }
        }
    }
}

/// The adjoint of [`unfold_3x3_into`]: adds each patch value back onto the input cell it was
/// cut from (values that fell on the zero padding are dropped). `out` is overwritten.
pub fn fold_3x3(patches: &[f32], batch: usize, h: usize, w: usize, c: usize, out: &mut [f32]) {
    assert_eq!(patches.len(), batch * h * w * 9 * c, "patch buffer size");
    assert_eq!(out.len(), batch * h * w * c, "map size");
    out.iter_mut().for_each(|v| *v = 0.0);
    let row = 9 * c;
    for b in 0..batch {
        let src = &patches[b * h * w * row..(b + 1) * h * w * row];
        let dst = &mut out[b * h * w * c..(b + 1) * h * w * c];
        for y in 0..h {
            for x in 0..w {
                let patch = &src[(y * w + x) * row..(y * w + x + 1) * row];
                for dy in 0..3 {
                    let sy = y + dy;
                    if sy == 0 || sy > h {
                        continue;
                    }
                    for dx in 0..3 {
                        let sx = x + dx;
                        if sx == 0 || sx > w {
                            continue;
                        }
                        let cell = ((sy - 1) * w + (sx - 1)) * c;
                        let p = &patch[(dy * 3 + dx) * c..(dy * 3 + dx + 1) * c];
                        dst[cell..cell + c]
                            .iter_mut()
                            .zip(p)
                            .for_each(|(o, v)| *o += v);
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::encoders::unfold_3x3;
    use burn::tensor::module::{conv2d, max_pool2d};
    use burn::tensor::ops::{ConvOptions, MaxPoolOptions};
    use burn::tensor::{Device, Tensor, TensorData};
    use rand::rngs::ChaCha12Rng;
    use rand::SeedableRng;

    #[test]
    fn fold_is_the_adjoint_of_unfold() {
        let (b, h, w, c) = (2, 4, 3, 2);
        let x: Vec<f32> = (0..b * h * w * c)
            .map(|i| (i as f32 * 0.37).sin())
            .collect();
        let p: Vec<f32> = (0..b * h * w * 9 * c)
            .map(|i| (i as f32 * 0.11).cos())
            .collect();
        let ux = unfold_3x3(&x, b, h, w, c);
        let mut fp = vec![0.0; x.len()];
        fold_3x3(&p, b, h, w, c, &mut fp);
        let lhs: f64 = ux.iter().zip(&p).map(|(a, b)| (a * b) as f64).sum();
        let rhs: f64 = x.iter().zip(&fp).map(|(a, b)| (a * b) as f64).sum();
        assert!(
            (lhs - rhs).abs() < 1e-4 * lhs.abs().max(1.0),
            "{lhs} vs {rhs}"
        );
    }

    #[test]
    fn max_pool_takes_the_largest_of_each_window_and_drops_odd_edges() {
        // One 3×3 single-channel map: only the top-left 2×2 window fits.
        let x = [1.0, 5.0, 9.0, 3.0, 2.0, 9.0, 9.0, 9.0, 9.0];
        let (mut out, mut at) = (Vec::new(), Vec::new());
        max_pool_2x2(&x, 1, 3, 3, 1, &mut out, &mut at);
        assert_eq!(out, vec![5.0]);
        assert_eq!(at, vec![1]);
    }

    fn tensor<const D: usize>(v: Vec<f32>, shape: [usize; D], device: &Device) -> Tensor<D> {
        Tensor::from_data(TensorData::new(v, shape), device).require_grad()
    }

    /// Host logits and gradients equal burn's autodiff of the same network built from burn's
    /// `conv2d`, `max_pool2d` and tensor ops, on the same parameters, input and dropout mask.
    #[test]
    fn forward_and_backward_match_burn_autodiff() {
        let config = ClassifierConfig {
            conv_channels: vec![3, 4, 5],
            trunk_layers: 2,
            trunk_width: 6,
            dropout: 0.3,
        };
        let shape = ImageShape {
            height: 5,
            width: 4,
            channels: 2,
        };
        let (batch, classes) = (3, 4);
        let net = ClassifierNet::new(&config, shape, classes).unwrap();
        let mut rng = ChaCha12Rng::seed_from_u64(5);
        let mut params = net.init(&mut rng);
        // γ, β off their trivial values.
        for (i, v) in params.iter_mut().enumerate() {
            *v += 0.05 * (((i * 7919) % 17) as f32 / 17.0 - 0.5);
        }
        let images: Vec<f32> = (0..batch * shape.len())
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let mask = net.dropout_mask(batch, &mut rng);
        assert!(mask.contains(&0.0), "the test should drop something");
        let cl: Vec<f32> = (0..batch * classes)
            .map(|i| (i % 5) as f32 * 0.1 - 0.2)
            .collect();
        let ce: Vec<f32> = (0..batch * 6)
            .map(|i| (i % 3) as f32 * 0.05 - 0.05)
            .collect();

        let mut fwd = ClassifierForward::default();
        net.forward_into(&params, &images, batch, &mask, &mut fwd);
        let mut g_host = vec![0.0; params.len()];
        net.backward(&params, &mut fwd, &cl, Some(&ce), &mut g_host);

        // The same network in burn.
        let device = Device::flex().autodiff();
        let slot = |name: &str| net.slots().iter().find(|s| s.name == name).unwrap().clone();
        let values = |s: &Slot| params[s.offset..s.offset + s.len].to_vec();
        let mut vecs: Vec<(Slot, Tensor<1>)> = Vec::new();
        let mut mats: Vec<(Slot, Tensor<2>)> = Vec::new();
        let mut conv_ws: Vec<(Slot, Tensor<4>, usize, usize)> = Vec::new();
        let mut x =
            Tensor::<4>::from_data(TensorData::new(images.clone(), [batch, 5, 4, 2]), &device)
                .permute([0, 3, 1, 2]);
        let mut c_in = 2;
        for (i, &c_out) in config.conv_channels.iter().enumerate() {
            let ws = slot(&format!("conv.{i}.weight"));
            let host_w = values(&ws);
            // Host rows are (dy, dx, c_in); burn's weight is [c_out, c_in, 3, 3].
            let mut bw = vec![0.0f32; host_w.len()];
            for dy in 0..3 {
                for dx in 0..3 {
                    for ci in 0..c_in {
                        for co in 0..c_out {
                            bw[((co * c_in + ci) * 3 + dy) * 3 + dx] =
                                host_w[((dy * 3 + dx) * c_in + ci) * c_out + co];
                        }
                    }
                }
            }
            let w = tensor(bw, [c_out, c_in, 3, 3], &device);
            let bs = slot(&format!("conv.{i}.bias"));
            let b = tensor(values(&bs), [c_out], &device);
            x = conv2d(
                x,
                w.clone(),
                Some(b.clone()),
                ConvOptions::new([1, 1], [1, 1], [1, 1], 1),
            )
            .clamp_min(0.0);
            if i % 2 == 1 {
                x = max_pool2d(x, MaxPoolOptions::new([2, 2]));
            }
            conv_ws.push((ws, w, c_in, c_out));
            vecs.push((bs, b));
            c_in = c_out;
        }
        let [_, c, h, w] = x.dims();
        let m = Tensor::<4>::from_data(TensorData::new(mask.clone(), [batch, 1, 1, c]), &device)
            .permute([0, 3, 1, 2]);
        let mut z = (x * m).permute([0, 2, 3, 1]).reshape([batch, h * w * c]);
        let mut d_in = h * w * c;
        for i in 0..2 {
            let ws = slot(&format!("trunk.{i}.weight"));
            let wt = tensor(values(&ws), [d_in, 6], &device);
            let mut leaf = |name: String| {
                let s = slot(&name);
                let t = tensor(values(&s), [6], &device);
                vecs.push((s, t.clone()));
                t
            };
            let b = leaf(format!("trunk.{i}.bias"));
            let g = leaf(format!("trunk.{i}.gamma"));
            let be = leaf(format!("trunk.{i}.beta"));
            let y = z.matmul(wt.clone()) + b.unsqueeze();
            let mean = y.clone().mean_dim(1);
            let centred = y - mean;
            let var = centred.clone().square().mean_dim(1);
            let xhat = centred / (var + crate::host_ops::LN_EPS).sqrt();
            z = (xhat * g.unsqueeze() + be.unsqueeze()).clamp_min(0.0);
            mats.push((ws, wt));
            d_in = 6;
        }
        let hw = slot("head.weight");
        let hwt = tensor(values(&hw), [6, classes], &device);
        let hb = slot("head.bias");
        let hbt = tensor(values(&hb), [classes], &device);
        let logits = z.clone().matmul(hwt.clone()) + hbt.clone().unsqueeze();
        mats.push((hw, hwt));
        vecs.push((hb, hbt));

        let burn_logits: Vec<f32> = logits.clone().into_data().try_to_vec().unwrap();
        for (a, b) in fwd.logits.iter().zip(&burn_logits) {
            assert!((a - b).abs() < 1e-4 * (1.0 + b.abs()), "logit {a} vs {b}");
        }
        let burn_z: Vec<f32> = z.clone().into_data().try_to_vec().unwrap();
        for (a, b) in fwd.embedding().iter().zip(&burn_z) {
            assert!(
                (a - b).abs() < 1e-4 * (1.0 + b.abs()),
                "embedding {a} vs {b}"
            );
        }
        let loss =
            (logits * Tensor::<2>::from_data(TensorData::new(cl, [batch, classes]), &device)).sum()
                + (z * Tensor::<2>::from_data(TensorData::new(ce, [batch, 6]), &device)).sum();
        let grads = loss.backward();
        let scale = g_host.iter().fold(0.0f32, |m, g| m.max(g.abs()));
        let read =
            |g: Option<Tensor<1>>| -> Vec<f32> { g.unwrap().into_data().try_to_vec().unwrap() };
        let mut compared: Vec<(Slot, Vec<f32>)> = Vec::new();
        for (s, t) in &vecs {
            compared.push((s.clone(), read(t.grad(&grads).map(|g| g.reshape([-1])))));
        }
        for (s, t) in &mats {
            compared.push((s.clone(), read(t.grad(&grads).map(|g| g.reshape([-1])))));
        }
        for (s, t, c_in, c_out) in &conv_ws {
            let g = read(t.grad(&grads).map(|g| g.reshape([-1])));
            let mut host_order = vec![0.0f32; g.len()];
            for dy in 0..3 {
                for dx in 0..3 {
                    for ci in 0..*c_in {
                        for co in 0..*c_out {
                            host_order[((dy * 3 + dx) * c_in + ci) * c_out + co] =
                                g[((co * c_in + ci) * 3 + dy) * 3 + dx];
                        }
                    }
                }
            }
            compared.push((s.clone(), host_order));
        }
        let checked = compared.len();
        assert_eq!(checked, net.slots().len(), "every parameter compared");
        for (s, g) in compared {
            for (k, gb) in g.iter().enumerate() {
                let gh = g_host[s.offset + k];
                assert!(
                    (gh - gb).abs() <= 2e-3 * scale + 1e-5,
                    "{} [{k}]: host {gh} burn {gb}",
                    s.name
                );
            }
        }
        assert!(checked >= 8, "only {checked} gradients compared");
    }
}
