//! The frame pipeline of envpool's Atari envs, one step at a time: max over the last two
//! emulator frames, area-interpolated resize of the grayscale screen to 84 × 84, and the
//! stack of the last frames. Pure functions on `u8` buffers, tested on their own.
//!
//! Consecutive Atari frames differ in a few rows (the moving sprites), so both costly steps
//! redo only what changed: [`PaletteScreen`] converts a screen's palette indices to gray row
//! by row where the indices changed, and [`AreaResize`] keeps the horizontal sums of unchanged
//! source rows and the output rows that depend only on them. The results are those of the
//! whole computation, bit for bit.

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
///
/// It remembers the last screen it resized, with each row's horizontal sums and the output.
/// A source row equal to the same row of the last screen keeps its sums, and an output row
/// whose source rows are all unchanged keeps its values: consecutive Atari frames differ in a
/// few rows (the moving sprites), so most of the work is a row comparison. The result is the
/// same as resizing from scratch, since every value is a function of the rows it comes from.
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
    /// The last screen resized (`in_height × in_width`), whose rows `scratch` holds.
    last_screen: Vec<u8>,
    /// The last output, `out_height × out_width`.
    last_output: Vec<u8>,
    /// Whether `last_screen` and `last_output` hold a screen yet.
    primed: bool,
    /// Per source row: whether it differed from the last screen's.
    changed: Vec<bool>,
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
    /// factor of at least 1 and below 3, and rows of at most 512 pixels.
    pub fn new(in_height: usize, in_width: usize, out_height: usize, out_width: usize) -> Self {
        assert!(
            out_height <= in_height
                && out_width <= in_width
                && in_height < 3 * out_height
                && in_width < 3 * out_width,
            "area resize shrinks by a factor in [1, 3)"
        );
        assert!(in_width <= MAX_WIDTH, "rows up to {MAX_WIDTH} pixels");
        Self {
            in_height,
            in_width,
            out_height,
            out_width,
            rows: axis_taps(in_height, out_height),
            cols: axis_taps(in_width, out_width),
            scratch: vec![0.0; in_height * out_width],
            acc: vec![0.0; out_width],
            last_screen: vec![0; in_height * in_width],
            last_output: vec![0; out_height * out_width],
            primed: false,
            changed: vec![true; in_height],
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
        let iw = self.in_width;
        self.apply_rows(
            |r, row| row.copy_from_slice(&src[r * iw..(r + 1) * iw]),
            dst,
        );
    }

    /// [`AreaResize::apply`] of the pixel-wise maximum of `a` and `b` ([`max_pool`]),
    /// without storing it whole.
    pub fn apply_max(&mut self, a: &[u8], b: &[u8], dst: &mut [u8]) {
        let n = self.in_height * self.in_width;
        assert!(a.len() == n && b.len() == n);
        let iw = self.in_width;
        self.apply_rows(
            |r, row| {
                let line = r * iw..(r + 1) * iw;
                max_pool(&a[line.clone()], &b[line], row);
            },
            dst,
        );
    }

    /// The resize of the screen whose row `r` the `source` writes into the row it is given.
    #[inline(always)]
    fn apply_rows(&mut self, mut source: impl FnMut(usize, &mut [u8]), dst: &mut [u8]) {
        assert_eq!(dst.len(), self.out_height * self.out_width);
        let (iw, ow) = (self.in_width, self.out_width);
        let mut line = [0u8; MAX_WIDTH];
        let line = &mut line[..iw];
        let mut wide = [0f32; MAX_WIDTH + MAX_TAPS];
        let rows = self
            .last_screen
            .chunks_exact_mut(iw)
            .zip(self.scratch.chunks_exact_mut(ow))
            .zip(&mut self.changed);
        for (r, ((last, sums), changed)) in rows.enumerate() {
            source(r, line);
            *changed = !self.primed || *last != *line;
            if !*changed {
                continue;
            }
            last.copy_from_slice(line);
            for (x, &v) in wide.iter_mut().zip(line.iter()) {
                *x = v as f32;
            }
            for (o, c) in sums.iter_mut().zip(&self.cols) {
                let x = &wide[c.first..c.first + MAX_TAPS];
                let w = c.weights;
                *o = x[0] * w[0] + x[1] * w[1] + x[2] * w[2] + x[3] * w[3];
            }
        }
        for (t, out) in self.rows.iter().zip(self.last_output.chunks_exact_mut(ow)) {
            let taps = t.weights.iter().enumerate().filter(|(_, &w)| w != 0.0);
            if !taps.clone().any(|(k, _)| self.changed[t.first + k]) {
                continue;
            }
            self.acc.fill(0.0);
            for (k, &wk) in taps {
                let line = &self.scratch[(t.first + k) * ow..(t.first + k + 1) * ow];
                for (a, &v) in self.acc.iter_mut().zip(line) {
                    *a += wk * v;
                }
            }
            for (o, &a) in out.iter_mut().zip(&self.acc) {
                *o = round_ties_even(a).clamp(0.0, 255.0) as u8;
            }
        }
        self.primed = true;
        dst.copy_from_slice(&self.last_output);
    }
}

/// Marks an index a [`GrayTable`] has not learned.
const UNKNOWN: u16 = 0x100;

/// The gray value of each of ALE's 256 palette indices, learned from screens the emulator
/// gave both as palette indices and in its own grayscale, so the table is ALE's conversion by
/// construction (none is written down here).
#[derive(Debug, Clone, PartialEq)]
pub struct GrayTable {
    gray: [u16; 256],
}

impl Default for GrayTable {
    fn default() -> Self {
        Self {
            gray: [UNKNOWN; 256],
        }
    }
}

impl GrayTable {
    /// Learns the gray value of every index in `indices` from `gray`, the same screen in
    /// grayscale. An index seen earlier with another value is an error: the emulator's
    /// conversion would not be a function of the index.
    pub fn learn(&mut self, indices: &[u8], gray: &[u8]) -> Result<(), String> {
        assert_eq!(indices.len(), gray.len());
        for (&i, &g) in indices.iter().zip(gray) {
            let known = &mut self.gray[i as usize];
            if *known != UNKNOWN && *known != g as u16 {
                return Err(format!(
                    "palette index {i} shows as gray {g} and, earlier, as gray {known}"
                ));
            }
            *known = g as u16;
        }
        Ok(())
    }

    /// Indices learned so far.
    pub fn learned(&self) -> usize {
        self.gray.iter().filter(|&&g| g != UNKNOWN).count()
    }
}

/// One screen kept as palette indices and as gray values, updated from each new palette
/// screen row by row: only rows whose indices changed are looked up in the [`GrayTable`]
/// (consecutive frames differ in a few rows). A screen with an index the table has not
/// learned is taken whole from the emulator's own grayscale, and the table learns from it.
#[derive(Debug, Clone)]
pub struct PaletteScreen {
    width: usize,
    indices: Vec<u8>,
    gray: Vec<u8>,
    /// Whether `indices` are the palette indices of `gray`.
    primed: bool,
}

impl PaletteScreen {
    /// A blank screen of `height × width` pixels.
    pub fn new(height: usize, width: usize) -> Self {
        Self {
            width,
            indices: vec![0; height * width],
            gray: vec![0; height * width],
            primed: false,
        }
    }

    /// The screen's gray values.
    pub fn gray(&self) -> &[u8] {
        &self.gray
    }

    /// The screen becomes the palette screen `fresh`. `grayscale` writes the same screen in
    /// the emulator's grayscale; it is called only when `fresh` holds an index `table` has not
    /// learned. An error says the emulator's gray values contradict the table's (the gray
    /// values are the emulator's all the same): the caller should stop reading palettes.
    pub fn update(
        &mut self,
        fresh: &[u8],
        table: &mut GrayTable,
        grayscale: impl FnOnce(&mut [u8]),
    ) -> Result<(), String> {
        assert_eq!(fresh.len(), self.indices.len());
        let w = self.width;
        let mut seen = 0u16;
        let rows = self
            .indices
            .chunks_exact_mut(w)
            .zip(self.gray.chunks_exact_mut(w))
            .zip(fresh.chunks_exact(w));
        for ((indices, gray), fresh) in rows {
            if self.primed && *indices == *fresh {
                continue;
            }
            for (g, &i) in gray.iter_mut().zip(fresh) {
                let v = table.gray[i as usize];
                seen |= v;
                *g = v as u8;
            }
            indices.copy_from_slice(fresh);
        }
        self.primed = true;
        if seen & UNKNOWN == 0 {
            return Ok(());
        }
        grayscale(&mut self.gray);
        let learned = table.learn(fresh, &self.gray);
        self.primed = learned.is_ok();
        learned
    }

    /// The screen becomes the gray screen `grayscale` writes (its indices unknown).
    pub fn set_gray(&mut self, grayscale: impl FnOnce(&mut [u8])) {
        grayscale(&mut self.gray);
        self.primed = false;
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

    /// The resize written the plain way, one row-major row at a time, taps gathered per
    /// output pixel: what [`AreaResize::apply`] must equal to the bit.
    fn resize_row_by_row(r: &AreaResize, src: &[u8]) -> Vec<u8> {
        let (iw, ow) = (r.in_width, r.out_width);
        let mut scratch = vec![0f32; r.in_height * ow];
        for (src_row, out) in src.chunks_exact(iw).zip(scratch.chunks_exact_mut(ow)) {
            let mut row: Vec<f32> = src_row.iter().map(|&v| v as f32).collect();
            row.extend([0.0; MAX_TAPS]);
            for (o, c) in out.iter_mut().zip(&r.cols) {
                let x = &row[c.first..];
                let w = c.weights;
                *o = x[0] * w[0] + x[1] * w[1] + x[2] * w[2] + x[3] * w[3];
            }
        }
        let mut dst = vec![];
        for t in &r.rows {
            let mut acc = vec![0f32; ow];
            for (k, &wk) in t.weights.iter().enumerate().filter(|(_, &w)| w != 0.0) {
                let line = &scratch[(t.first + k) * ow..(t.first + k + 1) * ow];
                for (a, &v) in acc.iter_mut().zip(line) {
                    *a += wk * v;
                }
            }
            dst.extend(
                acc.iter()
                    .map(|&a| a.round_ties_even().clamp(0.0, 255.0) as u8),
            );
        }
        dst
    }

    /// Bytes of a small xorshift generator: screens with every value and every neighbour.
    fn noise(n: usize, seed: u64) -> Vec<u8> {
        let mut x = seed | 1;
        (0..n)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                (x >> 24) as u8
            })
            .collect()
    }

    #[test]
    fn the_resize_equals_the_row_by_row_one_bit_for_bit_over_changing_screens() {
        for (ih, iw, oh, ow) in [
            (210, 160, 84, 84),
            (13, 7, 5, 4),
            (8, 9, 8, 5),
            (3, 5, 2, 2),
        ] {
            let n = ih * iw;
            let mut r = AreaResize::new(ih, iw, oh, ow);
            let mut dst = vec![0u8; oh * ow];
            let mut screen = noise(n, 1);
            let other = noise(n, 2);
            for step in 0..12u64 {
                // Some steps change nothing, some a few rows, some everything.
                match step % 4 {
                    0 => {}
                    1 => {
                        let row = (step as usize * 5) % ih;
                        screen[row * iw..(row + 1) * iw].copy_from_slice(&noise(iw, step));
                    }
                    2 => screen[(step as usize * 7) % n] ^= 0x55,
                    _ => screen = noise(n, step + 10),
                }
                r.apply(&screen, &mut dst);
                assert_eq!(
                    dst,
                    resize_row_by_row(&r, &screen),
                    "{ih}×{iw}, step {step}"
                );
                let mut pooled = vec![0u8; n];
                max_pool(&screen, &other, &mut pooled);
                r.apply_max(&screen, &other, &mut dst);
                assert_eq!(
                    dst,
                    resize_row_by_row(&r, &pooled),
                    "max, {ih}×{iw}, {step}"
                );
            }
        }
    }

    #[test]
    fn a_palette_screen_converts_changed_rows_and_learns_new_indices_from_the_emulator() {
        let (h, w) = (6, 5);
        // The "emulator's" conversion: even indices, a made-up gray.
        let emulator_gray = |fresh: &[u8]| -> Vec<u8> {
            fresh.iter().map(|&i| (i as u32 * 37 % 251) as u8).collect()
        };
        let asked = std::cell::Cell::new(0);
        let update = |screen: &mut PaletteScreen, table: &mut GrayTable, fresh: &[u8]| {
            let truth = emulator_gray(fresh);
            screen
                .update(fresh, table, |out| {
                    asked.set(asked.get() + 1);
                    out.copy_from_slice(&truth);
                })
                .unwrap();
            assert_eq!(screen.gray(), truth);
        };
        let mut table = GrayTable::default();
        let mut screen = PaletteScreen::new(h, w);
        let mut fresh: Vec<u8> = (0..h * w).map(|k| (k % 4 * 2) as u8).collect();
        // First screen: 4 new indices, learned from the emulator.
        update(&mut screen, &mut table, &fresh);
        assert_eq!(table.learned(), 4);
        // Rows changed to known indices, then a new index in one row, then nothing changed.
        fresh[w..2 * w].copy_from_slice(&[6, 6, 4, 2, 0]);
        update(&mut screen, &mut table, &fresh);
        fresh[4 * w + 3] = 200;
        update(&mut screen, &mut table, &fresh);
        update(&mut screen, &mut table, &fresh);
        assert_eq!(
            asked.get(),
            2,
            "the emulator is asked only for a screen with a new index"
        );
        assert_eq!(table.learned(), 5);
        // A gray screen set directly does not count as the indices' conversion.
        screen.set_gray(|out| out.fill(9));
        assert_eq!(screen.gray(), vec![9; h * w]);
        update(&mut screen, &mut table, &fresh);
        assert_eq!(asked.get(), 2);
        // The emulator contradicting the table (on a screen with a new index, so it is asked)
        // is an error naming the index; the screen keeps the emulator's values.
        let mut odd = fresh.clone();
        odd[0] = 100;
        let mut wrong = emulator_gray(&odd);
        wrong[1] ^= 1;
        let err = screen
            .update(&odd, &mut table, |out| out.copy_from_slice(&wrong))
            .unwrap_err();
        assert!(err.contains(&format!("palette index {}", odd[1])), "{err}");
        assert_eq!(screen.gray(), wrong);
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
