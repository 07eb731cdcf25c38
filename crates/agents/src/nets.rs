//! Network building blocks (docs/algorithms.md §4, the paper's code).
//!
//! The trunk's output is the *embedding*: the representation SIGReg and the other
//! regularizers act on, and the diagnostics measure.

use burn::module::{Module, Param};
use burn::nn::{Initializer, LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};

use crate::spec::{DenseLayer, DenseSpec, NormSpec};

/// Shape of an MLP trunk. Defaults are the paper's Atari trunk: 8 layers of width 512 with
/// LayerNorm.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MlpTrunkConfig {
    /// Number of Linear layers.
    pub layers: usize,
    /// Width of every layer (and of the embedding).
    pub width: usize,
    /// LayerNorm after every Linear (PQN: on; PPO: off).
    pub layer_norm: bool,
}

impl Default for MlpTrunkConfig {
    fn default() -> Self {
        Self {
            layers: 8,
            width: 512,
            layer_norm: true,
        }
    }
}

/// A Linear layer with orthogonal weights of the given gain and zero bias (docs/algorithms.md §4).
pub fn orthogonal_linear(d_input: usize, d_output: usize, gain: f64, device: &Device) -> Linear {
    let mut linear = LinearConfig::new(d_input, d_output)
        .with_initializer(Initializer::Zeros)
        .init(device);
    linear.weight = Param::from_tensor(orthogonal([d_input, d_output], gain, device));
    linear.bias = Some(Param::from_tensor(Tensor::zeros([d_output], device)));
    linear
}

/// The Linear layer of `spec`: orthogonal weight of its gain, zero bias. The agents' specs
/// start orthogonal ([`crate::spec::NetworkSpec::check_agent`]).
pub(crate) fn linear_of(spec: &DenseSpec, device: &Device) -> Linear {
    let gain = spec
        .init
        .gain()
        .expect("an agent network's spec is checked to start orthogonal");
    orthogonal_linear(spec.d_in, spec.d_out, gain, device)
}

/// The LayerNorm of `spec`, if any (γ = 1, β = 0).
pub(crate) fn norm_of(spec: &Option<NormSpec>, device: &Device) -> Option<LayerNorm> {
    spec.as_ref()
        .map(|n| LayerNormConfig::new(n.width).init(device))
}

/// An orthogonal weight of `shape` times `gain`, as PyTorch's `orthogonal_`: the weight seen
/// as a matrix `shape[0] × (product of the rest)` has orthonormal columns when it has at least
/// as many rows as columns, orthonormal rows otherwise. Drawn as the Q of the QR of a standard
/// normal matrix from the device's generator, columns signed by R's diagonal (so Q is
/// Haar-distributed).
///
/// Why not burn's `Initializer::Orthogonal`: its QR on burn-flex takes minutes for the Atari
/// network's matrices, faer's well under a second (docs/results/fast-path-notes.md).
pub fn orthogonal<const D: usize>(shape: [usize; D], gain: f64, device: &Device) -> Tensor<D> {
    use burn::tensor::{Distribution, TensorData};
    let rows = shape[0];
    let cols: usize = shape[1..].iter().product();
    let normal: Vec<f32> =
        Tensor::<2>::random([rows, cols], Distribution::Normal(0.0, 1.0), device)
            .into_data()
            .try_to_vec()
            .expect("f32 draws");
    let out = orthogonal_values(rows, cols, &normal, gain);
    Tensor::from_data(TensorData::new(out, shape), device)
}

/// The values of a `rows × cols` row-major matrix with orthonormal columns (rows ≥ cols) or
/// rows (rows < cols), times `gain`, from `rows · cols` standard normal draws: the Q of their
/// QR, each column signed by R's diagonal so Q is Haar-distributed (PyTorch's `orthogonal_`).
pub fn orthogonal_values(rows: usize, cols: usize, normal: &[f32], gain: f64) -> Vec<f32> {
    assert_eq!(normal.len(), rows * cols, "one draw per entry");
    // Q of a tall matrix: transpose a wide one and back.
    let tall = rows >= cols;
    let (m, n) = if tall { (rows, cols) } else { (cols, rows) };
    let g = faer::Mat::<f64>::from_fn(m, n, |i, j| {
        let (r, c) = if tall { (i, j) } else { (j, i) };
        normal[r * cols + c] as f64
    });
    let qr = g.qr();
    let q = qr.compute_thin_Q();
    let r = qr.thin_R();
    let mut out = vec![0f32; rows * cols];
    for i in 0..m {
        for j in 0..n {
            let sign = if r[(j, j)] < 0.0 { -1.0 } else { 1.0 };
            let v = (gain * sign * q[(i, j)]) as f32;
            let (row, col) = if tall { (i, j) } else { (j, i) };
            out[row * cols + col] = v;
        }
    }
    out
}

impl MlpTrunkConfig {
    /// Builds the trunk for inputs of width `d_input`: the chain of an MLP
    /// [`crate::torso::NetworkConfig`] of these sizes (orthogonal init with gain √2).
    pub fn init(&self, d_input: usize, device: &Device) -> MlpTrunk {
        let config = crate::torso::NetworkConfig {
            trunk: crate::torso::TrunkKind::Mlp,
            layers: self.layers,
            width: self.width,
            layer_norm: self.layer_norm,
            ..Default::default()
        };
        let spec = config.spec(crate::encoders::InputLayout::Flat { size: d_input }, 1, 1.0);
        let crate::spec::TrunkSpec::Chain(layers) = &spec.trunk else {
            unreachable!("an MLP config's trunk is a chain")
        };
        MlpTrunk::from_spec(layers, device)
    }
}

/// `Linear → [LayerNorm] → ReLU` repeated, the last layer without its ReLU, so the output
/// is the pre-activation embedding (PQN: after the last LayerNorm; PPO: the last Linear).
#[derive(Module, Debug)]
pub struct MlpTrunk {
    layers: Vec<Linear>,
    norms: Vec<LayerNorm>,
}

impl MlpTrunk {
    /// The chain `layers` of a [`crate::spec::TrunkSpec::Chain`] (which
    /// [`crate::spec::NetworkSpec::check_agent`] has checked: LayerNorm on all or none, ReLU on all
    /// but the last). Weights are drawn in chain order.
    pub(crate) fn from_spec(layers: &[DenseLayer], device: &Device) -> Self {
        let linears = layers.iter().map(|l| linear_of(&l.dense, device)).collect();
        let norms = layers
            .iter()
            .filter_map(|l| norm_of(&l.norm, device))
            .collect();
        MlpTrunk {
            layers: linears,
            norms,
        }
    }

    /// `[batch, d_input] → [batch, width]`.
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        self.forward_with_activations(x).0
    }

    /// The weight matrices, `[d_in, d_out]` each (what a Parseval penalty acts on).
    pub fn weights(&self) -> Vec<Tensor<2>> {
        self.layers.iter().map(|l| l.weight.val()).collect()
    }

    /// Like [`MlpTrunk::forward`], also returning every post-ReLU activation (the last one is
    /// `relu(embedding)`, what a head sees), for dormancy.
    pub fn forward_with_activations(&self, x: Tensor<2>) -> (Tensor<2>, Vec<Tensor<2>>) {
        let last = self.layers.len().saturating_sub(1);
        let mut h = x;
        let mut acts = Vec::with_capacity(self.layers.len());
        for (i, layer) in self.layers.iter().enumerate() {
            h = layer.forward(h);
            if let Some(norm) = self.norms.get(i) {
                h = norm.forward(h);
            }
            if i < last {
                h = relu(h);
                acts.push(h.clone());
            }
        }
        acts.push(relu(h.clone()));
        (h, acts)
    }
}

/// A residual trunk (Castanyer et al. 2025, docs/algorithms.md §4): `g = LN(Linear(x))`, then
/// `blocks` blocks `x ← x + LN(W₁ relu(LN(W₀ relu(x))))`, plus `g` in each block when
/// `global_skip` (the multi-skip trunk), then `LN(Linear(x))`, the embedding (no activation,
/// as the MLP trunk's last layer). Every Linear is `width → width` but the first; orthogonal
/// init with gain √2, zero biases, as the MLP trunk. Without LayerNorm the norms are left out.
///
/// Follows SPEC §4's formula, which is the reference's: IsoGaussian-DRL `models/mlp.py`
/// `ResidualBlock.forward` (lines 112-122) opens the block with the ReLU, `x + LN(W₁
/// relu(LN(W₀ relu(x))))` with no activation after the sum, and `MultiSkipResidualBlock` (lines
/// 183-192) adds the global skip to that sum.
#[derive(Module, Debug)]
pub struct ResidualTrunk {
    input: Linear,
    input_norm: Option<LayerNorm>,
    blocks: Vec<ResidualBlock>,
    output: Linear,
    output_norm: Option<LayerNorm>,
    global_skip: bool,
}

/// One block of a [`ResidualTrunk`]: `LN(W₁ relu(LN(W₀ relu(x))))`.
#[derive(Module, Debug)]
pub struct ResidualBlock {
    w0: Linear,
    n0: Option<LayerNorm>,
    w1: Linear,
    n1: Option<LayerNorm>,
}

impl ResidualTrunk {
    /// The trunk of a [`crate::spec::TrunkSpec::Residual`] (checked by
    /// [`crate::spec::NetworkSpec::check_agent`]); weights drawn in the order input, each block's W₀
    /// and W₁, output.
    pub(crate) fn from_spec(
        input: &DenseLayer,
        blocks: &[[DenseLayer; 2]],
        output: &DenseLayer,
        global_skip: bool,
        device: &Device,
    ) -> Self {
        let input_linear = linear_of(&input.dense, device);
        let input_norm = norm_of(&input.norm, device);
        let blocks = blocks
            .iter()
            .map(|[first, second]| ResidualBlock {
                w0: linear_of(&first.dense, device),
                n0: norm_of(&first.norm, device),
                w1: linear_of(&second.dense, device),
                n1: norm_of(&second.norm, device),
            })
            .collect();
        Self {
            input: input_linear,
            input_norm,
            blocks,
            output: linear_of(&output.dense, device),
            output_norm: norm_of(&output.norm, device),
            global_skip,
        }
    }

    /// The weight matrices in order (input, each block's W₀ and W₁, output).
    pub fn weights(&self) -> Vec<Tensor<2>> {
        let mut w = vec![self.input.weight.val()];
        for b in &self.blocks {
            w.push(b.w0.weight.val());
            w.push(b.w1.weight.val());
        }
        w.push(self.output.weight.val());
        w
    }

    /// `[batch, d_input] → [batch, width]`, with the post-ReLU activations: each block's
    /// `relu(LN(W₀ relu(x)))`, then `relu(embedding)`.
    pub fn forward_with_activations(&self, x: Tensor<2>) -> (Tensor<2>, Vec<Tensor<2>>) {
        let norm = |n: &Option<LayerNorm>, h: Tensor<2>| match n {
            Some(n) => n.forward(h),
            None => h,
        };
        let mut h = norm(&self.input_norm, self.input.forward(x));
        let g = h.clone();
        let mut acts = Vec::with_capacity(self.blocks.len() + 1);
        for b in &self.blocks {
            let a = relu(norm(&b.n0, b.w0.forward(relu(h.clone()))));
            acts.push(a.clone());
            let y = norm(&b.n1, b.w1.forward(a));
            h = h + y;
            if self.global_skip {
                h = h + g.clone();
            }
        }
        let e = norm(&self.output_norm, self.output.forward(h));
        acts.push(relu(e.clone()));
        (e, acts)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trunk_maps_to_its_width_with_layer_norm_statistics() {
        let device = Device::flex();
        let trunk = MlpTrunkConfig {
            layers: 3,
            width: 16,
            layer_norm: true,
        }
        .init(5, &device);
        let x = Tensor::<2>::ones([4, 5], &device);
        let y = trunk.forward(x);
        assert_eq!(y.dims(), [4, 16]);
        // The last LayerNorm (gamma 1, beta 0) leaves every row with mean 0 and variance 1.
        let v: Vec<f32> = y.into_data().try_to_vec().unwrap();
        for row in v.chunks(16) {
            let m = row.iter().sum::<f32>() / 16.0;
            let var = row.iter().map(|x| (x - m).powi(2)).sum::<f32>() / 16.0;
            assert!(m.abs() < 1e-4 && (var - 1.0).abs() < 1e-2, "{m} {var}");
        }
    }

    /// Gram matrix of the rows (`rows_gram`) or the columns of a row-major matrix.
    fn gram(w: &[f32], rows: usize, cols: usize, of_rows: bool) -> Vec<f64> {
        let (n, len) = if of_rows { (rows, cols) } else { (cols, rows) };
        let at = |v: usize, t: usize| {
            if of_rows {
                w[v * cols + t]
            } else {
                w[t * cols + v]
            }
        };
        let mut g = vec![0.0; n * n];
        for a in 0..n {
            for b in 0..n {
                g[a * n + b] = (0..len).map(|t| at(a, t) as f64 * at(b, t) as f64).sum();
            }
        }
        g
    }

    /// Wide matrices get orthonormal rows (a 4 → 16 Linear, the Nature CNN's first conv seen
    /// as 32 × 256), tall ones orthonormal columns; different draws differ.
    #[test]
    fn orthogonal_weights_follow_pytorch_for_wide_tall_and_conv_shapes() {
        let device = Device::flex();
        device.seed(5);
        let check = |w: Vec<f32>, rows: usize, cols: usize, gain: f64| {
            let of_rows = rows < cols;
            let g = gram(&w, rows, cols, of_rows);
            let n = rows.min(cols);
            for a in 0..n {
                for b in 0..n {
                    let want = if a == b { gain * gain } else { 0.0 };
                    assert!(
                        (g[a * n + b] - want).abs() < 1e-4,
                        "{rows}×{cols} gram[{a},{b}]"
                    );
                }
            }
        };
        let wide: Vec<f32> = orthogonal([4, 16], 1.5, &device)
            .into_data()
            .try_to_vec()
            .unwrap();
        check(wide.clone(), 4, 16, 1.5);
        let tall: Vec<f32> = orthogonal([16, 4], 1.0, &device)
            .into_data()
            .try_to_vec()
            .unwrap();
        check(tall, 16, 4, 1.0);
        let conv: Vec<f32> = orthogonal([32, 4, 8, 8], std::f64::consts::SQRT_2, &device)
            .into_data()
            .try_to_vec()
            .unwrap();
        check(conv, 32, 256, std::f64::consts::SQRT_2);
        let again: Vec<f32> = orthogonal([4, 16], 1.5, &device)
            .into_data()
            .try_to_vec()
            .unwrap();
        assert_ne!(wide, again);
    }

    #[test]
    fn orthogonal_init_has_orthogonal_columns_of_the_gain_and_zero_bias() {
        let device = Device::flex();
        let l = orthogonal_linear(8, 4, 2.0, &device);
        let w = l.weight.val();
        let gram: Vec<f32> = w
            .clone()
            .transpose()
            .matmul(w)
            .into_data()
            .try_to_vec()
            .unwrap();
        for i in 0..4 {
            for j in 0..4 {
                let expected = if i == j { 4.0 } else { 0.0 };
                assert!((gram[i * 4 + j] - expected).abs() < 1e-4, "{gram:?}");
            }
        }
        let b: Vec<f32> = l.bias.unwrap().val().into_data().try_to_vec().unwrap();
        assert!(b.iter().all(|&x| x == 0.0));
    }
}
