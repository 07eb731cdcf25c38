//! Convolution as a matmul over patches: the patch cutting (im2col) and its adjoint, the
//! scatter-add of patch gradients back onto the map (col2im), for every convolution of the
//! fast path (the MinAtar grid conv, the Nature CNN, the classifier's convs).
//!
//! Maps are channels last (`[batch, height, width, channels]`, HWC), and a patch is ordered
//! (kernel row, kernel column, channel), as a flax/TF kernel `[k, k, C, out]` flattens. Each
//! kernel row of a patch is one contiguous run of k·C values of the (padded) map, so cutting a
//! patch is k copies. The Nature CNN's first layer reads channel-first frames in burn's weight
//! order instead ([`im2col_chw`]); [`permute_to_patch_order`] and [`add_from_patch_order`]
//! move burn's `[out, in, kh, kw]` weights into patch order and their gradients back.

use rayon::prelude::*;

use crate::host_ops::sized;

/// The shape of one convolution: input map, square kernel, stride and zero padding.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct ConvGeometry {
    pub(crate) c_in: usize,
    pub(crate) h_in: usize,
    pub(crate) w_in: usize,
    pub(crate) kernel: usize,
    pub(crate) stride: usize,
    /// Zero cells added on each side.
    pub(crate) pad: usize,
}

impl ConvGeometry {
    /// The geometry, or why the kernel does not fit the padded map.
    pub(crate) fn new(
        [h_in, w_in, c_in]: [usize; 3],
        kernel: usize,
        stride: usize,
        pad: usize,
    ) -> Result<Self, String> {
        if kernel == 0 || stride == 0 {
            return Err(format!(
                "a convolution needs kernel ≥ 1 and stride ≥ 1 (got {kernel}, {stride})"
            ));
        }
        if h_in + 2 * pad < kernel || w_in + 2 * pad < kernel {
            return Err(format!(
                "a {h_in} × {w_in} map (padding {pad}) is smaller than the {kernel} × {kernel} kernel"
            ));
        }
        Ok(Self {
            c_in,
            h_in,
            w_in,
            kernel,
            stride,
            pad,
        })
    }

    /// Output rows.
    pub(crate) fn h_out(&self) -> usize {
        (self.h_in + 2 * self.pad - self.kernel) / self.stride + 1
    }

    /// Output columns.
    pub(crate) fn w_out(&self) -> usize {
        (self.w_in + 2 * self.pad - self.kernel) / self.stride + 1
    }

    /// Output positions per sample.
    pub(crate) fn positions(&self) -> usize {
        self.h_out() * self.w_out()
    }

    /// Values per patch, k·k·C.
    pub(crate) fn patch(&self) -> usize {
        self.kernel * self.kernel * self.c_in
    }

    /// Values per input map.
    fn map(&self) -> usize {
        self.h_in * self.w_in * self.c_in
    }

    fn padded_width(&self) -> usize {
        self.w_in + 2 * self.pad
    }
}

/// Patches of `batch` HWC maps, each value times `scale`: `[batch·positions, patch]` into a
/// buffer of exactly that size (every value is written), positions row-major.
pub(crate) fn im2col(x: &[f32], batch: usize, g: &ConvGeometry, scale: f32, out: &mut [f32]) {
    assert_eq!(x.len(), batch * g.map(), "map buffer size");
    assert_eq!(
        out.len(),
        batch * g.positions() * g.patch(),
        "patch buffer size"
    );
    // With padding or a scale, each map is first copied into a zero-bordered scaled one, so
    // every kernel row stays one contiguous run.
    let staged = g.pad > 0 || scale != 1.0;
    let (ph, pw) = (g.h_in + 2 * g.pad, g.padded_width());
    let mut padded = if staged {
        vec![0.0f32; ph * pw * g.c_in]
    } else {
        Vec::new()
    };
    let (c, p) = (g.c_in, g.pad);
    let row_len = g.w_in * c;
    for (map, dst) in x
        .chunks_exact(g.map())
        .zip(out.chunks_exact_mut(g.positions() * g.patch()))
    {
        let src: &[f32] = if staged {
            for y in 0..g.h_in {
                let to = &mut padded[((y + p) * pw + p) * c..((y + p) * pw + p) * c + row_len];
                let from = &map[y * row_len..(y + 1) * row_len];
                if scale == 1.0 {
                    to.copy_from_slice(from);
                } else {
                    to.iter_mut().zip(from).for_each(|(d, s)| *d = s * scale);
                }
            }
            &padded
        } else {
            map
        };
        cut_patches(src, g, dst);
    }
}

/// Patches of one (padded) map `src` of width `g.padded_width()`.
#[inline(always)]
fn cut_patches(src: &[f32], g: &ConvGeometry, dst: &mut [f32]) {
    let (k, s, c) = (g.kernel, g.stride, g.c_in);
    let (wo, pw) = (g.w_out(), g.padded_width());
    let run = k * c;
    for (pos, patch) in dst.chunks_exact_mut(g.patch()).enumerate() {
        let (oy, ox) = (pos / wo, pos % wo);
        for kh in 0..k {
            let at = ((oy * s + kh) * pw + ox * s) * c;
            patch[kh * run..(kh + 1) * run].copy_from_slice(&src[at..at + run]);
        }
    }
}

/// [`im2col`] of a batch with one sample per rayon task (the Nature CNN's large frames).
pub(crate) fn par_im2col(x: &[f32], batch: usize, g: &ConvGeometry, out: &mut [f32]) {
    assert_eq!(x.len(), batch * g.map(), "map buffer size");
    out.par_chunks_mut(g.positions() * g.patch())
        .zip(x.par_chunks(g.map()))
        .for_each(|(dst, src)| im2col(src, 1, g, 1.0, dst));
}

/// The adjoint of [`im2col`] at scale 1: every patch value added back onto the map cell it was
/// cut from (values on the padding are dropped). `dx` (`batch` maps) is overwritten.
pub(crate) fn col2im(dpatch: &[f32], batch: usize, g: &ConvGeometry, dx: &mut [f32]) {
    assert_eq!(
        dpatch.len(),
        batch * g.positions() * g.patch(),
        "patch buffer size"
    );
    assert_eq!(dx.len(), batch * g.map(), "map buffer size");
    let (c, p) = (g.c_in, g.pad);
    let pw = g.padded_width();
    let mut padded = if p > 0 {
        vec![0.0f32; (g.h_in + 2 * p) * pw * c]
    } else {
        Vec::new()
    };
    let row_len = g.w_in * c;
    for (map, src) in dx
        .chunks_exact_mut(g.map())
        .zip(dpatch.chunks_exact(g.positions() * g.patch()))
    {
        if p == 0 {
            map.fill(0.0);
            add_patches(src, g, map);
            continue;
        }
        padded.fill(0.0);
        add_patches(src, g, &mut padded);
        for y in 0..g.h_in {
            let from = &padded[((y + p) * pw + p) * c..((y + p) * pw + p) * c + row_len];
            map[y * row_len..(y + 1) * row_len].copy_from_slice(from);
        }
    }
}

/// Adds one sample's patches onto its (padded) map.
#[inline(always)]
fn add_patches(src: &[f32], g: &ConvGeometry, dst: &mut [f32]) {
    let (k, s, c) = (g.kernel, g.stride, g.c_in);
    let (wo, pw) = (g.w_out(), g.padded_width());
    let run = k * c;
    for (pos, patch) in src.chunks_exact(g.patch()).enumerate() {
        let (oy, ox) = (pos / wo, pos % wo);
        for kh in 0..k {
            let at = ((oy * s + kh) * pw + ox * s) * c;
            dst[at..at + run]
                .iter_mut()
                .zip(&patch[kh * run..(kh + 1) * run])
                .for_each(|(d, v)| *d += v);
        }
    }
}

/// [`col2im`] of a batch with one sample per rayon task.
pub(crate) fn par_col2im(dpatch: &[f32], batch: usize, g: &ConvGeometry, dx: &mut [f32]) {
    assert_eq!(dx.len(), batch * g.map(), "map buffer size");
    dx.par_chunks_mut(g.map())
        .zip(dpatch.par_chunks(g.positions() * g.patch()))
        .for_each(|(dst, src)| col2im(src, 1, g, dst));
}

/// Patches of channel-first frames (`[batch, C, H, W]`, no padding) in burn's weight order
/// (channel, kernel row, kernel column), times `scale`, one sample per rayon task.
pub(crate) fn im2col_chw(obs: &[f32], g: &ConvGeometry, scale: f32, patches: &mut [f32]) {
    assert_eq!(g.pad, 0, "channel-first patches are cut without padding");
    let (k, s) = (g.kernel, g.stride);
    let wo = g.w_out();
    patches
        .par_chunks_mut(g.positions() * g.patch())
        .zip(obs.par_chunks(g.map()))
        .for_each(|(dst, src)| {
            for (pos, patch) in dst.chunks_exact_mut(g.patch()).enumerate() {
                let (oy, ox) = (pos / wo, pos % wo);
                let mut at = 0;
                for ic in 0..g.c_in {
                    for kh in 0..k {
                        let start = (ic * g.h_in + oy * s + kh) * g.w_in + ox * s;
                        for (d, &v) in patch[at..at + k].iter_mut().zip(&src[start..start + k]) {
                            *d = v * scale;
                        }
                        at += k;
                    }
                }
            }
        });
}

/// burn's `[out, in, kh, kw]` conv weight → patch order `[out, kh, kw, in]`.
pub(crate) fn permute_to_patch_order(w: &[f32], g: &ConvGeometry, out: &mut Vec<f32>) {
    sized(out, w.len());
    let kk = g.kernel * g.kernel;
    for (src, dst) in w
        .chunks_exact(g.patch())
        .zip(out.chunks_exact_mut(g.patch()))
    {
        for ic in 0..g.c_in {
            for t in 0..kk {
                dst[t * g.c_in + ic] = src[ic * kk + t];
            }
        }
    }
}

/// Adds a patch-order `[out, kh, kw, in]` gradient into burn's `[out, in, kh, kw]` layout.
pub(crate) fn add_from_patch_order(dw: &[f32], g: &ConvGeometry, grads: &mut [f32]) {
    let kk = g.kernel * g.kernel;
    for (src, dst) in dw
        .chunks_exact(g.patch())
        .zip(grads.chunks_exact_mut(g.patch()))
    {
        for ic in 0..g.c_in {
            for t in 0..kk {
                dst[ic * kk + t] += src[t * g.c_in + ic];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::module::conv2d;
    use burn::tensor::ops::ConvOptions;
    use burn::tensor::{Device, Tensor, TensorData};

    fn values(n: usize, seed: u64) -> Vec<f32> {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand::rngs::ChaCha12Rng::seed_from_u64(seed);
        (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect()
    }

    const GEOMETRIES: [([usize; 3], usize, usize, usize); 6] = [
        ([5, 4, 2], 3, 1, 1),
        ([10, 10, 3], 3, 1, 0),
        ([9, 7, 2], 4, 2, 0),
        ([8, 9, 3], 3, 2, 1),
        ([6, 6, 1], 2, 2, 0),
        ([7, 5, 2], 5, 1, 2),
    ];

    /// Patches times a patch-order kernel are burn's `conv2d` (NCHW, `[out, in, kh, kw]`) of the
    /// same map, for every stride and padding used here.
    #[test]
    fn patches_times_the_kernel_are_burns_convolution() {
        let device = Device::flex();
        let (batch, c_out) = (2, 3);
        for (i, &(shape, k, s, pad)) in GEOMETRIES.iter().enumerate() {
            let g = ConvGeometry::new(shape, k, s, pad).unwrap();
            let [h, w, c] = shape;
            let x = values(batch * g.map(), i as u64);
            let weight = values(c_out * g.patch(), 100 + i as u64);
            let mut patches = vec![f32::NAN; batch * g.positions() * g.patch()];
            im2col(&x, batch, &g, 0.5, &mut patches);
            let mut permuted = Vec::new();
            permute_to_patch_order(&weight, &g, &mut permuted);
            let rows = batch * g.positions();
            let mut ours = vec![0.0f32; rows * c_out];
            for r in 0..rows {
                for o in 0..c_out {
                    ours[r * c_out + o] = (0..g.patch())
                        .map(|j| patches[r * g.patch() + j] * permuted[o * g.patch() + j])
                        .sum();
                }
            }
            let nhwc =
                Tensor::<4>::from_data(TensorData::new(x.clone(), [batch, h, w, c]), &device);
            let kernel =
                Tensor::<4>::from_data(TensorData::new(weight.clone(), [c_out, c, k, k]), &device);
            let theirs = conv2d(
                nhwc.permute([0, 3, 1, 2]).mul_scalar(0.5),
                kernel,
                None,
                ConvOptions::new([s, s], [pad, pad], [1, 1], 1),
            );
            assert_eq!(theirs.dims(), [batch, c_out, g.h_out(), g.w_out()]);
            let theirs: Vec<f32> = theirs
                .permute([0, 2, 3, 1])
                .into_data()
                .try_to_vec()
                .unwrap();
            for (a, b) in ours.iter().zip(&theirs) {
                assert!((a - b).abs() < 1e-5, "geometry {i}: {a} vs {b}");
            }
        }
    }

    /// ⟨im2col(x), p⟩ = ⟨x, col2im(p)⟩ in f64 for random maps and patch gradients: col2im is
    /// the exact adjoint, so it is the patch cutting's backward. The parallel versions agree.
    #[test]
    fn col2im_is_the_adjoint_of_im2col() {
        let batch = 3;
        for (i, &(shape, k, s, pad)) in GEOMETRIES.iter().enumerate() {
            let g = ConvGeometry::new(shape, k, s, pad).unwrap();
            let x = values(batch * g.map(), i as u64);
            let p = values(batch * g.positions() * g.patch(), 50 + i as u64);
            let mut cut = vec![0.0; p.len()];
            im2col(&x, batch, &g, 1.0, &mut cut);
            let mut back = vec![f32::NAN; x.len()];
            col2im(&p, batch, &g, &mut back);
            let lhs: f64 = cut.iter().zip(&p).map(|(a, b)| *a as f64 * *b as f64).sum();
            let rhs: f64 = x
                .iter()
                .zip(&back)
                .map(|(a, b)| *a as f64 * *b as f64)
                .sum();
            assert!(
                (lhs - rhs).abs() < 1e-4 * lhs.abs().max(1.0),
                "geometry {i}: {lhs} vs {rhs}"
            );
            if pad == 0 {
                let mut par_cut = vec![0.0; p.len()];
                par_im2col(&x, batch, &g, &mut par_cut);
                assert_eq!(par_cut, cut);
                let mut par_back = vec![0.0; x.len()];
                par_col2im(&p, batch, &g, &mut par_back);
                assert_eq!(par_back, back);
            }
        }
    }

    #[test]
    fn a_kernel_larger_than_the_padded_map_is_refused() {
        let err = ConvGeometry::new([2, 5, 1], 4, 1, 0).unwrap_err();
        assert!(err.contains("2 × 5") && err.contains("4 × 4"), "{err}");
        assert!(ConvGeometry::new([2, 5, 1], 4, 1, 1).is_ok());
        assert!(ConvGeometry::new([5, 5, 1], 3, 0, 0).is_err());
    }

    /// Channel-first patches in burn's order times burn's weight are burn's convolution.
    #[test]
    fn channel_first_patches_are_burns_convolution() {
        let device = Device::flex();
        let (batch, c_out) = (2, 4);
        let g = ConvGeometry::new([11, 9, 2], 4, 2, 0).unwrap();
        let x = values(batch * g.map(), 7);
        let weight = values(c_out * g.patch(), 8);
        let mut patches = vec![0.0; batch * g.positions() * g.patch()];
        im2col_chw(&x, &g, 2.0, &mut patches);
        let theirs: Vec<f32> = conv2d(
            Tensor::<4>::from_data(TensorData::new(x, [batch, 2, 11, 9]), &device).mul_scalar(2.0),
            Tensor::<4>::from_data(TensorData::new(weight.clone(), [c_out, 2, 4, 4]), &device),
            None,
            ConvOptions::new([2, 2], [0, 0], [1, 1], 1),
        )
        .permute([0, 2, 3, 1])
        .into_data()
        .try_to_vec()
        .unwrap();
        let rows = batch * g.positions();
        for r in 0..rows {
            for o in 0..c_out {
                let ours: f32 = (0..g.patch())
                    .map(|j| patches[r * g.patch() + j] * weight[o * g.patch() + j])
                    .sum();
                assert!((ours - theirs[r * c_out + o]).abs() < 1e-4);
            }
        }
    }
}
