//! Observation encoders (docs/algorithms.md §4) and the host-side preparation of their inputs.
//!
//! - flat vectors (classic control) go straight to the trunk;
//! - MinAtar grids (`10 × 10 × C`, HWC) go through one 3×3 convolution (SAME or VALID padding,
//!   inputs optionally scaled) and LayerNorm over the channels of each cell (as the reference
//!   PQN's flax code, `purejaxql/pqn_minatar.py` lines 30–45: VALID, inputs / 255). The
//!   convolution is written as a Linear over 3×3 patches that the host cuts out of the
//!   observations: the network's first layer needs no gradient with respect to its input, so
//!   the unfold costs one pass over memory, and a matmul is several times faster than
//!   burn-flex's Conv2d on this shape (docs/results/fast-path-notes.md);
//! - Atari frames (`4 × 84 × 84`, CHW, raw 0–255 values) go through the Nature CNN, each conv
//!   followed by LayerNorm over (C, H, W) when it is on; the division by 255 is on the network
//!   side.

use crate::layers::conv::{im2col, ConvGeometry};
use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{Initializer, LayerNorm, Linear, PaddingConfig2d};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor, TensorData};
use serde::{Deserialize, Serialize};

use crate::nets::{linear_of, norm_of};
use crate::spec::{ConvSpec, DenseLayer};

/// Which encoder a network uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EncoderKind {
    /// Chosen from the observation shape: 1-D → flat, `10 × 10 × C` → minatar,
    /// `C × 84 × 84` → atari.
    Auto,
    /// No encoder: the observation vector is the trunk's input.
    Flat,
    /// One 3×3 convolution over a HWC grid (padding and input scale from the network config).
    Minatar,
    /// The Nature CNN over CHW frames.
    Atari,
}

/// Padding of the MinAtar grid's 3×3 convolution.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum GridPadding {
    /// Zero padding: every cell is a position (`10 × 10` positions on MinAtar).
    #[default]
    Same,
    /// No padding: `(H − 2) × (W − 2)` positions (`8 × 8` on MinAtar, purejaxql's choice).
    Valid,
}

impl GridPadding {
    /// Cells of padding on each side.
    fn cells(self) -> usize {
        match self {
            GridPadding::Same => 1,
            GridPadding::Valid => 0,
        }
    }
}

/// How observations become network input, fixed by the encoder and the observation shape.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum InputLayout {
    /// A vector of `size` values.
    Flat {
        /// Values per observation.
        size: usize,
    },
    /// A `height × width × channels` grid, cut into 3×3 patches.
    Grid {
        /// Rows.
        height: usize,
        /// Columns.
        width: usize,
        /// Channels.
        channels: usize,
        /// The convolution's padding.
        padding: GridPadding,
        /// Factor on the observation values (in the patches).
        scale: f32,
    },
    /// A `channels × height × width` image.
    Image {
        /// Channels (stacked frames).
        channels: usize,
        /// Rows.
        height: usize,
        /// Columns.
        width: usize,
    },
}

/// Why an encoder does not fit an observation space.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("the {encoder:?} encoder does not fit observations of shape {shape:?}: {reason}")]
pub struct EncoderMismatch {
    /// The encoder asked for.
    pub encoder: EncoderKind,
    /// The observation shape.
    pub shape: Vec<usize>,
    /// What it needs.
    pub reason: &'static str,
}

impl InputLayout {
    /// The layout for `encoder` on observations of `shape`.
    pub fn new(encoder: EncoderKind, shape: &[usize]) -> Result<Self, EncoderMismatch> {
        let mismatch = |reason| EncoderMismatch {
            encoder,
            shape: shape.to_vec(),
            reason,
        };
        let encoder = match encoder {
            EncoderKind::Auto => match shape {
                [_] => EncoderKind::Flat,
                [_, _, _] if shape[0] == 84 || shape[1] == 84 => EncoderKind::Atari,
                [_, _, _] => EncoderKind::Minatar,
                _ => EncoderKind::Flat,
            },
            other => other,
        };
        Ok(match (encoder, shape) {
            (EncoderKind::Flat, _) => InputLayout::Flat {
                size: shape.iter().product(),
            },
            (EncoderKind::Minatar, &[height, width, channels]) => InputLayout::Grid {
                height,
                width,
                channels,
                padding: GridPadding::Same,
                scale: 1.0,
            },
            (EncoderKind::Atari, &[channels, height, width]) => {
                if height < 36 || width < 36 {
                    return Err(mismatch(
                        "frames of at least 36 × 36 (the CNN's receptive field)",
                    ));
                }
                InputLayout::Image {
                    channels,
                    height,
                    width,
                }
            }
            _ => return Err(mismatch("a 3-D observation")),
        })
    }

    /// The same layout with a grid's `padding` and `scale` (other layouts are unchanged).
    pub fn with_grid(self, padding: GridPadding, scale: f32) -> Self {
        match self {
            InputLayout::Grid {
                height,
                width,
                channels,
                ..
            } => InputLayout::Grid {
                height,
                width,
                channels,
                padding,
                scale,
            },
            other => other,
        }
    }

    /// Output positions of a grid's convolution (`None` for other layouts).
    pub fn grid_positions(&self) -> Option<usize> {
        match *self {
            InputLayout::Grid {
                height,
                width,
                padding,
                ..
            } => {
                let p = 2 * padding.cells();
                Some((height + p).saturating_sub(2) * (width + p).saturating_sub(2))
            }
            _ => None,
        }
    }

    /// Values per observation.
    pub fn obs_size(&self) -> usize {
        match *self {
            InputLayout::Flat { size } => size,
            InputLayout::Grid {
                height,
                width,
                channels,
                ..
            } => height * width * channels,
            InputLayout::Image {
                channels,
                height,
                width,
            } => channels * height * width,
        }
    }

    /// The network input for `batch` observations stored back to back in `obs`.
    pub fn prepare(&self, obs: &[f32], batch: usize, device: &Device) -> NetInput {
        assert_eq!(obs.len(), batch * self.obs_size(), "observation batch size");
        match *self {
            InputLayout::Flat { size } => NetInput::Flat(Tensor::from_data(
                TensorData::new(obs.to_vec(), [batch, size]),
                device,
            )),
            InputLayout::Grid {
                height,
                width,
                channels,
                padding,
                scale,
            } => {
                let rows = batch * self.grid_positions().unwrap_or(0);
                let mut patches = vec![0.0f32; rows * 9 * channels];
                unfold_grid_into(
                    obs,
                    batch,
                    [height, width, channels],
                    padding,
                    scale,
                    &mut patches,
                );
                NetInput::Patches {
                    patches: Tensor::from_data(
                        TensorData::new(patches, [rows, 9 * channels]),
                        device,
                    ),
                    batch,
                }
            }
            InputLayout::Image {
                channels,
                height,
                width,
            } => NetInput::Image(Tensor::from_data(
                TensorData::new(obs.to_vec(), [batch, channels, height, width]),
                device,
            )),
        }
    }
}

/// 3×3 patches with zero padding (SAME) of HWC grids: `[batch·H·W, 9·C]`, each patch ordered
/// (row offset, column offset, channel), as a flax/TF kernel `[3, 3, C, out]` flattens.
pub fn unfold_3x3(obs: &[f32], batch: usize, h: usize, w: usize, c: usize) -> Vec<f32> {
    let mut out = vec![0.0f32; batch * h * w * 9 * c];
    unfold_3x3_into(obs, batch, h, w, c, &mut out);
    out
}

/// [`unfold_3x3`] into a buffer of exactly `batch·H·W·9·C` values (every one is written).
pub fn unfold_3x3_into(obs: &[f32], batch: usize, h: usize, w: usize, c: usize, out: &mut [f32]) {
    unfold_grid_into(obs, batch, [h, w, c], GridPadding::Same, 1.0, out);
}

/// 3×3 patches of HWC grids of shape `[h, w, c]` with `padding`, each value times `scale`:
/// `[batch·positions, 9·C]` into a buffer of exactly that size (every value is written),
/// patches ordered (row offset, column offset, channel) as a flax/TF kernel `[3, 3, C, out]`
/// flattens; positions row-major.
pub fn unfold_grid_into(
    obs: &[f32],
    batch: usize,
    [h, w, c]: [usize; 3],
    padding: GridPadding,
    scale: f32,
    out: &mut [f32],
) {
    match ConvGeometry::new([h, w, c], 3, 1, padding.cells()) {
        Ok(geometry) => im2col(obs, batch, &geometry, scale, out),
        // No positions: nothing to write.
        Err(_) => assert!(out.is_empty(), "patch buffer size"),
    }
}

/// A prepared batch of network input.
#[derive(Debug, Clone)]
pub enum NetInput {
    /// `[batch, size]`.
    Flat(Tensor<2>),
    /// `[batch·H·W, 9·C]` and the batch size.
    Patches {
        /// The patches.
        patches: Tensor<2>,
        /// Observations in the batch.
        batch: usize,
    },
    /// `[batch, C, H, W]`, raw values.
    Image(Tensor<4>),
}

/// The MinAtar encoder: Linear over 3×3 patches (= a 3×3 conv), LayerNorm over channels, ReLU.
#[derive(Module, Debug)]
pub struct GridConv {
    conv: Linear,
    norm: Option<LayerNorm>,
}

impl GridConv {
    /// The convolution of a [`crate::spec::EncoderSpec::Grid`]: its Dense over the patches
    /// and its LayerNorm, if any.
    pub(crate) fn from_spec(layer: &DenseLayer, device: &Device) -> Self {
        Self {
            conv: linear_of(&layer.dense, device),
            norm: norm_of(&layer.norm, device),
        }
    }

    /// Patches `[batch·H·W, 9·C]` → (features `[batch, H·W·out]`, activations
    /// `[batch·H·W, out]` whose columns are the channels).
    pub fn forward(&self, patches: Tensor<2>, batch: usize) -> (Tensor<2>, Tensor<2>) {
        let mut h = self.conv.forward(patches);
        if let Some(norm) = &self.norm {
            h = norm.forward(h);
        }
        let act = relu(h);
        let [rows, out] = act.dims();
        (act.clone().reshape([batch, rows / batch * out]), act)
    }
}

/// The Nature CNN: Conv(32, 8, s4) → Conv(64, 4, s2) → Conv(64, 3, s1), each with optional
/// LayerNorm over (C, H, W), then ReLU.
#[derive(Module, Debug)]
pub struct AtariConv {
    convs: Vec<Conv2d>,
    norms: Vec<LayerNorm>,
    scale: f64,
}

impl AtariConv {
    /// The Nature CNN of a [`crate::spec::EncoderSpec::Nature`] (checked by
    /// [`crate::spec::NetworkSpec::check_agent`]); weights drawn in layer order.
    pub(crate) fn from_spec(input_scale: f64, convs: &[ConvSpec], device: &Device) -> Self {
        let mut layers = Vec::new();
        let mut norms = Vec::new();
        for spec in convs {
            let mut conv = Conv2dConfig::new([spec.input[0], spec.c_out], [spec.kernel; 2])
                .with_stride([spec.stride; 2])
                .with_padding(PaddingConfig2d::Valid)
                .with_initializer(Initializer::Zeros)
                .init(device);
            conv.weight = burn::module::Param::from_tensor(crate::nets::orthogonal(
                [spec.c_out, spec.input[0], spec.kernel, spec.kernel],
                spec.gain,
                device,
            ));
            conv.bias = Some(burn::module::Param::from_tensor(Tensor::zeros(
                [spec.c_out],
                device,
            )));
            layers.push(conv);
            norms.extend(norm_of(&spec.norm, device));
        }
        Self {
            convs: layers,
            norms,
            scale: input_scale,
        }
    }

    /// `[batch, C, H, W]` → (features `[batch, 3136]`, each layer's post-ReLU output).
    pub fn forward(&self, x: Tensor<4>) -> (Tensor<2>, Vec<Tensor<4>>) {
        let mut outputs = Vec::with_capacity(self.convs.len());
        let mut h = x.mul_scalar(self.scale);
        for (i, conv) in self.convs.iter().enumerate() {
            h = conv.forward(h);
            if let Some(norm) = self.norms.get(i) {
                let [b, c, hh, ww] = h.dims();
                h = norm
                    .forward(h.reshape([b, c * hh * ww]))
                    .reshape([b, c, hh, ww]);
            }
            h = relu(h);
            outputs.push(h.clone());
        }
        let [b, c, hh, ww] = h.dims();
        (h.reshape([b, c * hh * ww]), outputs)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unfold_places_neighbours_and_zero_padding() {
        // 1 grid, 3×3, 2 channels: value = 10·cell + channel.
        let obs: Vec<f32> = (0..9)
            .flat_map(|cell| [10.0 * cell as f32, 10.0 * cell as f32 + 1.0])
            .collect();
        let p = unfold_3x3(&obs, 1, 3, 3, 2);
        assert_eq!(p.len(), 9 * 18);
        // The centre cell's patch is the whole grid in order.
        assert_eq!(&p[4 * 18..5 * 18], &obs[..]);
        // The top-left cell's patch: first row and column are padding.
        let tl = &p[0..18];
        assert_eq!(&tl[0..6], &[0.0; 6]); // dy = 0
        assert_eq!(&tl[6..8], &[0.0, 0.0]); // dy = 1, dx = 0
        assert_eq!(&tl[8..12], &[0.0, 1.0, 10.0, 11.0]); // cells 0, 1
        assert_eq!(&tl[14..18], &[30.0, 31.0, 40.0, 41.0]); // cells 3, 4
    }

    #[test]
    fn grid_conv_equals_a_direct_3x3_convolution() {
        let device = Device::flex();
        let (h, w, c, out) = (4, 5, 3, 2);
        let layer = DenseLayer {
            dense: crate::spec::DenseSpec {
                weight: "w".into(),
                bias: "b".into(),
                d_in: 9 * c,
                d_out: out,
                init: crate::spec::WeightInit::Orthogonal(std::f64::consts::SQRT_2),
            },
            norm: None,
            relu: true,
        };
        let conv = GridConv::from_spec(&layer, &device);
        let obs: Vec<f32> = (0..h * w * c)
            .map(|i| ((i * 7919) % 13) as f32 / 13.0 - 0.4)
            .collect();
        let input = InputLayout::Grid {
            height: h,
            width: w,
            channels: c,
            padding: GridPadding::Same,
            scale: 1.0,
        }
        .prepare(&obs, 1, &device);
        let NetInput::Patches { patches, batch } = input else {
            panic!()
        };
        let (features, _) = conv.forward(patches, batch);
        let got: Vec<f32> = features.into_data().try_to_vec().unwrap();
        let wt: Vec<f32> = conv.conv.weight.val().into_data().try_to_vec().unwrap(); // [9c, out]
        for y in 0..h {
            for x in 0..w {
                for o in 0..out {
                    let mut acc = 0.0f32;
                    for dy in 0..3 {
                        for dx in 0..3 {
                            let (sy, sx) = (y as isize + dy - 1, x as isize + dx - 1);
                            if sy < 0 || sx < 0 || sy >= h as isize || sx >= w as isize {
                                continue;
                            }
                            for ch in 0..c {
                                let v = obs[((sy as usize) * w + sx as usize) * c + ch];
                                acc += v * wt[(((dy * 3 + dx) as usize) * c + ch) * out + o];
                            }
                        }
                    }
                    let expected = acc.max(0.0);
                    let g = got[(y * w + x) * out + o];
                    assert!(
                        (g - expected).abs() < 1e-5,
                        "({y},{x},{o}) {g} vs {expected}"
                    );
                }
            }
        }
    }

    #[test]
    fn atari_cnn_maps_84x84_frames_to_3136_features() {
        let device = Device::flex();
        let layout = InputLayout::Image {
            channels: 4,
            height: 84,
            width: 84,
        };
        let spec = crate::NetworkConfig::default().spec(layout, 2, 0.01);
        assert_eq!(spec.encoder_output(), Ok(3136));
        let crate::spec::EncoderSpec::Nature { input_scale, convs } = &spec.encoder else {
            panic!("{spec}")
        };
        let cnn = AtariConv::from_spec(*input_scale, convs, &device);
        let x = Tensor::<4>::ones([2, 4, 84, 84], &device).mul_scalar(128.0);
        let (f, _) = cnn.forward(x);
        assert_eq!(f.dims(), [2, 3136]);
    }

    /// VALID padding keeps the positions whose 3×3 window lies inside the grid, and the
    /// scale multiplies every value: each patch value is read back from the grid by hand.
    #[test]
    fn valid_patches_are_the_inside_windows_scaled() {
        let (b, h, w, c) = (2, 5, 4, 3);
        let obs: Vec<f32> = (0..b * h * w * c).map(|i| i as f32).collect();
        let layout = InputLayout::new(EncoderKind::Minatar, &[h, w, c])
            .unwrap()
            .with_grid(GridPadding::Valid, 0.5);
        assert_eq!(layout.grid_positions(), Some(3 * 2));
        let mut out = vec![f32::NAN; b * 6 * 9 * c];
        unfold_grid_into(&obs, b, [h, w, c], GridPadding::Valid, 0.5, &mut out);
        for n in 0..b {
            for (pos, (y, x)) in (0..3).flat_map(|y| (0..2).map(move |x| (y, x))).enumerate() {
                for dy in 0..3 {
                    for dx in 0..3 {
                        for ch in 0..c {
                            let got = out[((n * 6 + pos) * 9 + dy * 3 + dx) * c + ch];
                            let cell = ((n * h + y + dy) * w + x + dx) * c + ch;
                            assert_eq!(got, 0.5 * obs[cell], "sample {n} position {pos}");
                        }
                    }
                }
            }
        }
        let same = InputLayout::new(EncoderKind::Minatar, &[10, 10, 4]).unwrap();
        assert_eq!(same.grid_positions(), Some(100));
        assert_eq!(
            same.with_grid(GridPadding::Valid, 1.0).grid_positions(),
            Some(64)
        );
    }

    #[test]
    fn auto_picks_the_encoder_from_the_shape() {
        assert_eq!(
            InputLayout::new(EncoderKind::Auto, &[4]).unwrap(),
            InputLayout::Flat { size: 4 }
        );
        assert_eq!(
            InputLayout::new(EncoderKind::Auto, &[10, 10, 4]).unwrap(),
            InputLayout::Grid {
                height: 10,
                width: 10,
                channels: 4,
                padding: GridPadding::Same,
                scale: 1.0,
            }
        );
        assert_eq!(
            InputLayout::new(EncoderKind::Auto, &[4, 84, 84]).unwrap(),
            InputLayout::Image {
                channels: 4,
                height: 84,
                width: 84
            }
        );
        let err = InputLayout::new(EncoderKind::Minatar, &[4])
            .unwrap_err()
            .to_string();
        assert!(err.contains("3-D"), "{err}");
    }
}
