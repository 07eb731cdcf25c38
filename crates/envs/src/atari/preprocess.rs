//! The frame pipeline of envpool's Atari envs, one step at a time: max over the last two
//! emulator frames, area-interpolated resize of the grayscale screen to 84 × 84, and the
//! stack of the last frames. Pure functions on `u8` buffers, tested on their own.

/// Height of every ALE screen.
pub const SCREEN_HEIGHT: usize = 210;
/// Width of every ALE screen.
pub const SCREEN_WIDTH: usize = 160;
/// Side of the preprocessed frame.
pub const FRAME_SIZE: usize = 84;

/// `out[i] = max(a[i], b[i])`: removes the flicker of sprites drawn every other frame.
pub fn max_pool(a: &[u8], b: &[u8], out: &mut [u8]) {
    for ((o, &x), &y) in out.iter_mut().zip(a).zip(b) {
        *o = x.max(y);
    }
}

/// Most source pixels one output pixel reads along an axis (a shrink factor below 3 touches
/// at most 4).
const MAX_TAPS: usize = 4;

/// One output index's source taps along one axis: the first source index and the weights of
/// it and the next ones (zero-padded), summing to one.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Taps {
    first: usize,
    weights: [f32; MAX_TAPS],
}

/// Area interpolation (OpenCV's `INTER_AREA` when shrinking): each output pixel is the mean of
/// the source over the output pixel's footprint, source pixels cut by the footprint's edge
/// counting with the covered fraction. Weights are precomputed; the pass is separable.
#[derive(Debug, Clone)]
pub struct AreaResize {
    in_height: usize,
    in_width: usize,
    out_height: usize,
    out_width: usize,
    rows: Vec<Taps>,
    cols: Vec<Taps>,
    /// Horizontal pass result, `in_height × out_width`.
    scratch: Vec<f32>,
    /// One output row being accumulated.
    acc: Vec<f32>,
}

fn axis_taps(n_in: usize, n_out: usize) -> Vec<Taps> {
    let scale = n_in as f64 / n_out as f64;
    (0..n_out)
        .map(|o| {
            let (lo, hi) = (o as f64 * scale, (o + 1) as f64 * scale);
            let first = lo.floor() as usize;
            let last = (hi.ceil() as usize).min(n_in);
            let mut weights = [0f32; MAX_TAPS];
            for (k, i) in (first..last).enumerate() {
                let overlap = (hi.min(i as f64 + 1.0) - lo.max(i as f64)).max(0.0);
                weights[k] = (overlap / scale) as f32;
            }
            Taps { first, weights }
        })
        .collect()
}

impl AreaResize {
    /// A resize from `in_height × in_width` to `out_height × out_width`, each shrunk by a
    /// factor of at least 1 and below 3.
    pub fn new(in_height: usize, in_width: usize, out_height: usize, out_width: usize) -> Self {
        assert!(
            out_height <= in_height
                && out_width <= in_width
                && in_height < 3 * out_height
                && in_width < 3 * out_width,
            "area resize shrinks by a factor in [1, 3)"
        );
        Self {
            in_height,
            in_width,
            out_height,
            out_width,
            rows: axis_taps(in_height, out_height),
            cols: axis_taps(in_width, out_width),
            scratch: vec![0.0; in_height * out_width],
            acc: vec![0.0; out_width],
        }
    }

    /// ALE's 210 × 160 screen to the 84 × 84 frame.
    pub fn atari() -> Self {
        Self::new(SCREEN_HEIGHT, SCREEN_WIDTH, FRAME_SIZE, FRAME_SIZE)
    }

    /// Resizes `src` (row-major, `in_height × in_width`) into `dst`, rounding to the nearest
    /// value with ties to even, as OpenCV's saturating cast does.
    ///
    /// The arithmetic is OpenCV's, in its order, so results agree to the last bit: each
    /// source row is first summed horizontally in `f32` (taps left to right), then the output
    /// row accumulates those sums top to bottom, each times its row weight. (Summing the
    /// other way round is faster but flips the rounding of about one pixel in 10⁴.)
    pub fn apply(&mut self, src: &[u8], dst: &mut [u8]) {
        assert_eq!(src.len(), self.in_height * self.in_width);
        assert_eq!(dst.len(), self.out_height * self.out_width);
        let (iw, ow) = (self.in_width, self.out_width);
        assert!(iw <= MAX_WIDTH, "rows up to {MAX_WIDTH} pixels");
        let mut row = [0f32; MAX_WIDTH + MAX_TAPS];
        for (src_row, out) in src.chunks_exact(iw).zip(self.scratch.chunks_exact_mut(ow)) {
            for (r, &v) in row.iter_mut().zip(src_row) {
                *r = v as f32;
            }
            for (o, c) in out.iter_mut().zip(&self.cols) {
                let w = &row[c.first..c.first + MAX_TAPS];
                *o = w[0] * c.weights[0]
                    + w[1] * c.weights[1]
                    + w[2] * c.weights[2]
                    + w[3] * c.weights[3];
            }
        }
        for (t, out) in self.rows.iter().zip(dst.chunks_exact_mut(ow)) {
            self.acc.fill(0.0);
            for (k, &wk) in t.weights.iter().enumerate() {
                if wk == 0.0 {
                    continue;
                }
                let line = &self.scratch[(t.first + k) * ow..(t.first + k + 1) * ow];
                for (a, &v) in self.acc.iter_mut().zip(line) {
                    *a += wk * v;
                }
            }
            for (o, &a) in out.iter_mut().zip(&self.acc) {
                *o = round_ties_even(a).clamp(0.0, 255.0) as u8;
            }
        }
    }
}

/// Widest source row [`AreaResize::apply`] takes.
const MAX_WIDTH: usize = 512;

/// `x` rounded to the nearest integer, ties to even, for `0 ≤ x < 2²³`: adding 2²³ leaves no
/// fraction bits, so the addition itself rounds (in the default rounding mode), and the
/// subtraction is exact. `f32::round_ties_even` is a library call on baseline x86-64, this
/// is two additions the compiler can vectorise.
#[inline(always)]
fn round_ties_even(x: f32) -> f32 {
    const SHIFT: f32 = 8_388_608.0;
    (x + SHIFT) - SHIFT
}

/// The last `depth` frames, oldest first when read out (envpool's channel order).
#[derive(Debug, Clone, PartialEq)]
pub struct FrameStack {
    frames: Vec<u8>,
    frame_len: usize,
    depth: usize,
    /// Slot of the oldest frame.
    head: usize,
}

impl FrameStack {
    /// An all-zero stack of `depth` frames of `frame_len` values.
    pub fn new(depth: usize, frame_len: usize) -> Self {
        assert!(depth > 0);
        Self {
            frames: vec![0; depth * frame_len],
            frame_len,
            depth,
            head: 0,
        }
    }

    /// Every slot set to `frame` (the first frame of a game).
    pub fn fill(&mut self, frame: &[u8]) {
        for slot in self.frames.chunks_exact_mut(self.frame_len) {
            slot.copy_from_slice(frame);
        }
        self.head = 0;
    }

    /// Drops the oldest frame and appends `frame` as the newest.
    pub fn push(&mut self, frame: &[u8]) {
        let h = self.head;
        self.frames[h * self.frame_len..(h + 1) * self.frame_len].copy_from_slice(frame);
        self.head = (h + 1) % self.depth;
    }

    /// The frames, oldest first.
    fn frames_in_order(&self) -> impl Iterator<Item = &[u8]> {
        let n = self.frame_len;
        (0..self.depth).map(move |k| {
            let slot = (self.head + k) % self.depth;
            &self.frames[slot * n..(slot + 1) * n]
        })
    }

    /// The stack, oldest frame first, into `out` (`depth × frame_len` values).
    pub fn write(&self, out: &mut [u8]) {
        for (o, f) in out
            .chunks_exact_mut(self.frame_len)
            .zip(self.frames_in_order())
        {
            o.copy_from_slice(f);
        }
    }

    /// The same as `f32` copies of the 0–255 values (the [`crate::Env`] view).
    pub fn write_widened(&self, out: &mut [f32]) {
        for (o, f) in out
            .chunks_exact_mut(self.frame_len)
            .zip(self.frames_in_order())
        {
            for (o, &v) in o.iter_mut().zip(f) {
                *o = v as f32;
            }
        }
    }

    /// Values in the whole stack.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// Whether the stack holds no values (never, for a valid stack).
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// The stack in read-out order as bytes, for checkpoints.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = vec![0; self.frames.len()];
        self.write(&mut out);
        out
    }

    /// Restores a stack written by [`FrameStack::to_bytes`].
    pub fn load_bytes(&mut self, bytes: &[u8]) -> Result<(), String> {
        if bytes.len() != self.frames.len() {
            return Err(format!(
                "frame stack of {} values, expected {}",
                bytes.len(),
                self.frames.len()
            ));
        }
        self.frames.copy_from_slice(bytes);
        self.head = 0;
        Ok(())
    }
}

/// The sign of a reward (−1, 0 or 1): DQN's reward clipping.
pub fn clip_reward(r: f64) -> f64 {
    if r > 0.0 {
        1.0
    } else if r < 0.0 {
        -1.0
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn max_pool_takes_the_brighter_pixel() {
        let mut out = [0u8; 4];
        max_pool(&[1, 200, 3, 0], &[5, 100, 3, 255], &mut out);
        assert_eq!(out, [5, 200, 3, 255]);
    }

    #[test]
    fn integer_factor_area_resize_is_the_block_mean() {
        // 4 × 4 → 2 × 2: each output is the mean of a 2 × 2 block (25, 45: 24.999... and
        // 45.000... in f32 both round to the block mean).
        let src: Vec<u8> = (0..16).map(|v| v * 10).collect();
        let mut r = AreaResize::new(4, 4, 2, 2);
        let mut dst = [0u8; 4];
        r.apply(&src, &mut dst);
        // Blocks: {0,10,40,50} → 25, {20,30,60,70} → 45, {80,90,120,130} → 105, ...
        assert_eq!(dst, [25, 45, 105, 125]);
    }

    #[test]
    fn fractional_area_resize_weighs_cut_pixels_by_their_covered_part() {
        // One row 3 → 2: output 0 covers [0, 1.5): pixel 0 fully, pixel 1 half →
        // (a + b/2) / 1.5; output 1 covers [1.5, 3): (b/2 + c) / 1.5.
        let mut r = AreaResize::new(1, 3, 1, 2);
        let mut dst = [0u8; 2];
        r.apply(&[30, 60, 90], &mut dst);
        assert_eq!(dst, [40, 80]);
        // Rounding is to nearest: (0 + 1/2) / 1.5 = 0.33 → 0, (1/2 + 1) / 1.5 = 1.
        r.apply(&[0, 1, 1], &mut dst);
        assert_eq!(dst, [0, 1]);
    }

    /// The two-addition rounding is `f32::round_ties_even` on the resize's whole range,
    /// halves included.
    #[test]
    fn rounding_by_addition_is_ties_to_even() {
        for k in 0..=(256 * 64) {
            let x = k as f32 / 64.0;
            assert_eq!(round_ties_even(x), x.round_ties_even(), "{x}");
            let y = f32::from_bits(x.to_bits() + 1);
            assert_eq!(round_ties_even(y), y.round_ties_even(), "{y}");
        }
    }

    #[test]
    fn atari_resize_keeps_a_flat_screen_flat_and_its_weights_sum_to_one() {
        let mut r = AreaResize::atari();
        let src = vec![137u8; SCREEN_HEIGHT * SCREEN_WIDTH];
        let mut dst = vec![0u8; FRAME_SIZE * FRAME_SIZE];
        r.apply(&src, &mut dst);
        assert!(dst.iter().all(|&v| v == 137));
        for taps in r.rows.iter().chain(&r.cols) {
            let s: f32 = taps.weights.iter().sum();
            assert!((s - 1.0).abs() < 1e-5, "{s}");
        }
        // 210 / 84 = 2.5 rows per output row: taps alternate 3 rows (1, 1, ½) and (½, 1, 1),
        // each over the 2.5 rows.
        assert_eq!(
            r.rows[0],
            Taps {
                first: 0,
                weights: [0.4, 0.4, 0.2, 0.0]
            }
        );
        assert_eq!(
            r.rows[1],
            Taps {
                first: 2,
                weights: [0.2, 0.4, 0.4, 0.0]
            }
        );
    }

    #[test]
    fn the_stack_reads_out_oldest_first() {
        let mut s = FrameStack::new(3, 2);
        s.fill(&[1, 1]);
        s.push(&[2, 2]);
        let mut out = [0u8; 6];
        s.write(&mut out);
        assert_eq!(out, [1, 1, 1, 1, 2, 2]);
        s.push(&[3, 3]);
        s.push(&[4, 4]);
        s.write(&mut out);
        assert_eq!(out, [2, 2, 3, 3, 4, 4]);
        let mut wide = [0f32; 6];
        s.write_widened(&mut wide);
        assert_eq!(wide, [2.0, 2.0, 3.0, 3.0, 4.0, 4.0]);
        let bytes = s.to_bytes();
        let mut t = FrameStack::new(3, 2);
        t.load_bytes(&bytes).unwrap();
        t.push(&[5, 5]);
        s.push(&[5, 5]);
        assert_eq!(t.to_bytes(), s.to_bytes());
        assert!(t.load_bytes(&[0; 5]).is_err());
    }

    #[test]
    fn reward_clipping_is_the_sign() {
        assert_eq!(clip_reward(400.0), 1.0);
        assert_eq!(clip_reward(-0.5), -1.0);
        assert_eq!(clip_reward(0.0), 0.0);
    }
}
