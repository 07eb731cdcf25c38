//! Dropout2d: whole channels of HWC maps zeroed or rescaled per image. Its forward and its
//! backward are the same product with the multipliers
//! ([`crate::classifier::ClassifierNet::dropout_mask`]).

/// Multiplies each channel of each image of HWC maps `x` by `mask[image, channel]`.
pub(crate) fn dropout2d(x: &mut [f32], mask: &[f32], batch: usize, c: usize) {
    let per_image = x.len() / batch;
    for (img, m) in x.chunks_exact_mut(per_image).zip(mask.chunks_exact(c)) {
        for px in img.chunks_exact_mut(c) {
            px.iter_mut().zip(m).for_each(|(v, k)| *v *= k);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_channel_of_each_image_is_scaled_by_its_multiplier() {
        // Two 1×2 images of two channels.
        let mut x = vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0];
        dropout2d(&mut x, &[0.0, 2.0, 2.0, 0.0], 2, 2);
        assert_eq!(x, vec![0.0, 4.0, 0.0, 8.0, 10.0, 0.0, 14.0, 0.0]);
    }
}
