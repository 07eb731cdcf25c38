//! Data parallelism on the CPU fast path with results independent of the thread count.
//!
//! A batch of rows (a minibatch, the acting batch) is cut into chunks of [`chunk_rows`] rows
//! ([`inference_chunk_rows`] where no backward follows) — a cut that depends on the batch size
//! and the network only. Each chunk's forward and backward run on rayon's
//! pool, and the chunks' parameter gradients are summed in chunk order (per element, so the
//! sum can itself be split over threads). One thread or sixteen compute the same numbers in
//! the same order, so a run's metrics and parameters are bit-identical whatever `--threads`
//! is. Statistics over the whole batch (the TD loss, the regularizer on the whole embedding)
//! are computed once on the gathered outputs.

use rayon::prelude::*;

use crate::host_net::{EmbeddingGrad, HostForward, HostQNet};
use crate::host_ops::with_idle_pool;

/// Below this many row × parameter products a batch is one chunk: splitting costs more
/// than it saves (the CartPole presets' 128-row minibatches of ≈ 68k-parameter networks stay
/// whole, and compute exactly as unchunked code; MinAtar's PQN network, 132k, splits).
const SMALL_WORK: usize = 12_000_000;

/// Networks from this many parameters get longer chunks: each chunk writes a whole weight
/// gradient, and with short chunks those writes (and their sum) outweigh the products.
const LARGE_NET: usize = 200_000;

/// Rows per chunk for `rows` rows of a network of `params` parameters: all of them for small
/// work, else 64 (256 for large networks). A function of the batch and the network, never of
/// the thread count.
pub fn chunk_rows(rows: usize, params: usize) -> usize {
    if rows.saturating_mul(params) < SMALL_WORK {
        rows.max(1)
    } else if params < LARGE_NET {
        64
    } else {
        256
    }
}

/// Rows per chunk of a forward that no backward follows (acting, the bootstrap values,
/// evaluation) for `rows` rows of a network of `params` parameters: as [`chunk_rows`], except
/// where that keeps a large network's batch whole although its products are too small for
/// faer's own split to pay (the 64-row acting batch of `ppo-minatar`'s 477k-parameter
/// network): that batch is cut into 32-row chunks, one per thread. The longer training
/// chunks of large networks pay for the weight gradient each chunk writes, which an inference
/// forward does not. The Atari network's 128-row batch (458M products) stays whole: faer
/// splits its products well. A function of the batch and the network, never of the thread
/// count.
pub fn inference_chunk_rows(rows: usize, params: usize) -> usize {
    let training = chunk_rows(rows, params);
    let work = rows.saturating_mul(params);
    if training >= rows && (SMALL_WORK..SPLIT_WORK).contains(&work) {
        INFERENCE_ROWS.min(rows.max(1))
    } else {
        training
    }
}

/// Rows per chunk of an inference batch that [`inference_chunk_rows`] cuts.
const INFERENCE_ROWS: usize = 32;

/// From this many row × parameter products a whole batch's products are large enough for
/// faer to split them over the pool (`host_ops::par`) about as well as chunks would.
const SPLIT_WORK: usize = 1 << 27;

/// The chunks of `rows` rows, `chunk` at a time: `(first row, rows)`.
pub fn spans(rows: usize, chunk: usize) -> Vec<(usize, usize)> {
    (0..rows.div_ceil(chunk))
        .map(|c| {
            let start = c * chunk;
            (start, chunk.min(rows - start))
        })
        .collect()
}

/// Forward of `rows` observations (`obs_size` values each) chunk by chunk, on the pool, into
/// `passes` (one per chunk, reused). With `train`, cut as [`chunk_rows`] says (the cut
/// [`backward`] follows); without, as [`inference_chunk_rows`] says.
pub fn forward(
    net: &HostQNet,
    params: &[f32],
    obs: &[f32],
    obs_size: usize,
    rows: usize,
    train: bool,
    passes: &mut Vec<HostForward>,
) {
    let chunk = if train {
        chunk_rows(rows, params.len())
    } else {
        inference_chunk_rows(rows, params.len())
    };
    forward_in(net, params, obs, obs_size, rows, chunk, passes);
}

/// [`forward`] with `chunk` rows per chunk.
fn forward_in(
    net: &HostQNet,
    params: &[f32],
    obs: &[f32],
    obs_size: usize,
    rows: usize,
    chunk: usize,
    passes: &mut Vec<HostForward>,
) {
    let spans = spans(rows, chunk);
    passes.resize_with(spans.len(), HostForward::default);
    if let ([pass], [(_, n)]) = (passes.as_mut_slice(), spans.as_slice()) {
        // One chunk: on this thread, its larger products split over the pool.
        with_idle_pool(|| net.forward_into(params, obs, *n, pass));
        return;
    }
    passes
        .par_iter_mut()
        .zip(&spans)
        .for_each(|(pass, &(start, n))| {
            net.forward_into(
                params,
                &obs[start * obs_size..(start + n) * obs_size],
                n,
                pass,
            )
        });
}

/// One per-row output of the chunks' passes, concatenated in row order.
pub fn gather(passes: &[HostForward], part: impl Fn(&HostForward) -> &[f32]) -> Vec<f32> {
    let mut out = Vec::with_capacity(passes.iter().map(|p| part(p).len()).sum());
    for p in passes {
        out.extend_from_slice(part(p));
    }
    out
}

/// A regularizer's embedding gradient as a dense `rows × width` buffer (`len` values), so
/// each chunk can take its rows of it.
pub fn dense_embedding_grad(grad: EmbeddingGrad<'_>, len: usize) -> Vec<f32> {
    match grad {
        EmbeddingGrad::Dense(d) => d.to_vec(),
        EmbeddingGrad::SigReg {
            scratch,
            directions,
        } => {
            let mut dz = vec![0.0f32; len];
            scratch.add_gradient_to(&mut dz, directions);
            dz
        }
    }
}

/// Backward of every chunk of `passes` (from [`forward`]) with head gradient `dq`
/// (`rows × outputs`) and a regularizer's embedding gradient `dz` (of all rows; made dense,
/// `rows × width`, when there are several chunks), each chunk into its own
/// buffer of `chunk_grads`, then their sum in chunk order into `grads` (`params.len()` long).
#[allow(clippy::too_many_arguments)]
pub fn backward(
    net: &HostQNet,
    params: &[f32],
    passes: &mut [HostForward],
    dq: &[f32],
    dz: Option<EmbeddingGrad<'_>>,
    width: usize,
    chunk_grads: &mut Vec<Vec<f32>>,
    grads: &mut [f32],
) {
    let rows: usize = passes.iter().map(|p| p.batch).sum();
    let outputs = dq.len() / rows.max(1);
    // The forward's chunks.
    let spans: Vec<(usize, usize)> = passes
        .iter()
        .scan(0, |start, p| {
            let span = (*start, p.batch);
            *start += p.batch;
            Some(span)
        })
        .collect();
    chunk_grads.resize_with(spans.len(), Vec::new);
    if let ([pass], [_]) = (&mut *passes, spans.as_slice()) {
        // One chunk: its gradient is the gradient, computed in place.
        with_idle_pool(|| net.backward(params, pass, dq, dz, grads));
        return;
    }
    let dz = dz.map(|d| dense_embedding_grad(d, rows * width));
    let dz = dz.as_deref();
    passes
        .par_iter_mut()
        .zip(chunk_grads.par_iter_mut())
        .zip(&spans)
        .for_each(|((pass, g), &(start, n))| {
            g.resize(params.len(), 0.0);
            let dz = dz.map(|d| EmbeddingGrad::Dense(&d[start * width..(start + n) * width]));
            net.backward(
                params,
                pass,
                &dq[start * outputs..(start + n) * outputs],
                dz,
                g,
            );
        });
    reduce(chunk_grads, grads);
}

/// `out = Σ_c parts[c]` with the chunks added in order for every element (`out` as long as
/// each part).
pub fn reduce(parts: &[Vec<f32>], out: &mut [f32]) {
    let len = out.len();
    const BLOCK: usize = 1 << 15;
    let sum_block = |(b, o): (usize, &mut [f32])| {
        let (at, n) = (b * BLOCK, o.len());
        o.copy_from_slice(&parts[0][at..at + n]);
        for p in &parts[1..] {
            o.iter_mut().zip(&p[at..at + n]).for_each(|(o, v)| *o += v);
        }
    };
    // Each element's sum is the same whichever thread computes its block.
    if len * parts.len() < 1 << 20 {
        out.chunks_mut(BLOCK).enumerate().for_each(sum_block);
    } else {
        out.par_chunks_mut(BLOCK).enumerate().for_each(sum_block);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spans_cover_the_rows_in_order() {
        assert_eq!(spans(128, 64), vec![(0, 64), (64, 64)]);
        assert_eq!(spans(130, 64), vec![(0, 64), (64, 64), (128, 2)]);
        assert_eq!(spans(5, 64), vec![(0, 5)]);
        assert!(spans(0, 64).is_empty());
        // pqn-cartpole's minibatch stays whole; pqn-minatar's and ppo-minatar's split.
        assert_eq!(chunk_rows(128, 68_000), 128);
        assert_eq!(chunk_rows(128, 132_467), 64);
        assert_eq!(chunk_rows(1024, 477_268), 256);
    }

    #[test]
    fn inference_cuts_differ_from_training_cuts_only_for_whole_mid_sized_batches() {
        // pqn-cartpole's and pqn-minatar's acting batches: as in training.
        assert_eq!(inference_chunk_rows(32, 68_610), 32);
        assert_eq!(inference_chunk_rows(128, 132_467), 64);
        // ppo-minatar's 64 envs: one training chunk, cut in two for inference.
        assert_eq!(chunk_rows(64, 477_268), 256);
        assert_eq!(inference_chunk_rows(64, 477_268), 32);
        // pqn-atari's 128 envs (faer splits the products) and ppo-atari's 8: whole.
        assert_eq!(inference_chunk_rows(128, 3_575_204), 256);
        assert_eq!(inference_chunk_rows(8, 1_685_000), 8);
        // A large minibatch keeps its training cut.
        assert_eq!(inference_chunk_rows(1024, 477_268), 256);
    }

    /// The chunked forward and backward agree with the whole-batch ones (only the order of
    /// the sums over rows differs), with a regularizer's embedding gradient, on the MinAtar
    /// network.
    #[test]
    fn chunked_passes_agree_with_whole_batch_passes() {
        use crate::encoders::{GridPadding, InputLayout};
        use crate::torso::{NetworkConfig, QNetwork};
        let config = NetworkConfig {
            conv_channels: 4,
            layers: 1,
            width: 16,
            layer_norm: true,
            ..Default::default()
        };
        let layout = InputLayout::Grid {
            height: 5,
            width: 5,
            channels: 2,
            padding: GridPadding::Valid,
            scale: 1.0,
        };
        let device = burn::tensor::Device::flex();
        device.seed(4);
        let q = QNetwork::new(&config, layout, 3, &device).unwrap();
        let (params, playout) = crate::params::flatten(&q);
        let net = HostQNet::new(&config, layout, 3, &playout).unwrap();
        let rows = 150; // 64 + 64 + 22
        let obs: Vec<f32> = (0..rows * 50)
            .map(|i| ((i * 37) % 11) as f32 / 11.0)
            .collect();
        let mut passes = Vec::new();
        forward_in(&net, &params, &obs, 50, rows, 64, &mut passes);
        assert_eq!(passes.len(), 3);
        let mut whole = net.forward(&params, &obs, rows);
        let q_chunked = gather(&passes, |f| &f.q);
        assert_eq!(q_chunked.len(), whole.q.len());
        for (a, b) in q_chunked.iter().zip(&whole.q) {
            assert!((a - b).abs() <= 1e-6 * (1.0 + b.abs()), "{a} vs {b}");
        }
        let dq: Vec<f32> = (0..rows * 3)
            .map(|i| ((i % 7) as f32 - 3.0) * 0.01)
            .collect();
        let dz: Vec<f32> = (0..rows * 16)
            .map(|i| ((i % 5) as f32 - 2.0) * 0.003)
            .collect();
        let (mut chunk_grads, mut g) = (Vec::new(), vec![0.0; params.len()]);
        backward(
            &net,
            &params,
            &mut passes,
            &dq,
            Some(EmbeddingGrad::Dense(&dz)),
            16,
            &mut chunk_grads,
            &mut g,
        );
        let mut want = vec![0.0f32; params.len()];
        net.backward(
            &params,
            &mut whole,
            &dq,
            Some(EmbeddingGrad::Dense(&dz)),
            &mut want,
        );
        let scale = want.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        for (i, (a, b)) in g.iter().zip(&want).enumerate() {
            assert!((a - b).abs() <= 1e-5 * scale, "parameter {i}: {a} vs {b}");
        }
    }

    #[test]
    fn the_reduction_adds_chunks_in_order_whatever_the_pool() {
        let parts: Vec<Vec<f32>> = (0..5)
            .map(|c| {
                (0..40_000)
                    .map(|i| ((i * 7 + c * 13) % 101) as f32 * 1e-3)
                    .collect()
            })
            .collect();
        let mut want = parts[0].clone();
        for p in &parts[1..] {
            want.iter_mut().zip(p).for_each(|(a, b)| *a += b);
        }
        for threads in [1, 2, 3] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let mut out = vec![0.0; want.len()];
            pool.install(|| reduce(&parts, &mut out));
            assert_eq!(out, want, "{threads} threads");
        }
    }
}
