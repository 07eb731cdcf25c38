//! Network building blocks (SPEC §4, the paper's code).
//!
//! The trunk's output is the *embedding*: the representation SIGReg and the other
//! regularizers act on, and the diagnostics measure.

use burn::module::{Module, Param};
use burn::nn::{Initializer, LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};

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

/// A Linear layer with orthogonal weights of the given gain and zero bias (SPEC §4).
pub fn orthogonal_linear(d_input: usize, d_output: usize, gain: f64, device: &Device) -> Linear {
    let mut linear = LinearConfig::new(d_input, d_output)
        .with_initializer(Initializer::Orthogonal { gain })
        .init(device);
    linear.bias = Some(Param::from_tensor(Tensor::zeros([d_output], device)));
    linear
}

impl MlpTrunkConfig {
    /// Builds the trunk for inputs of width `d_input`, orthogonal init with gain √2.
    pub fn init(&self, d_input: usize, device: &Device) -> MlpTrunk {
        let gain = std::f64::consts::SQRT_2;
        let layers = (0..self.layers)
            .map(|i| {
                orthogonal_linear(
                    if i == 0 { d_input } else { self.width },
                    self.width,
                    gain,
                    device,
                )
            })
            .collect();
        let norms = if self.layer_norm {
            (0..self.layers)
                .map(|_| LayerNormConfig::new(self.width).init(device))
                .collect()
        } else {
            Vec::new()
        };
        MlpTrunk { layers, norms }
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
