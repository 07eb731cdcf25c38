//! `isorl bench ...`: timing benchmarks on this machine.

use anyhow::{anyhow, Result};
use isorl_agents::nets::MlpTrunkConfig;
use isorl_geometry::SigRegConfig;
use isorl_lab::device::BackendChoice;

#[derive(clap::Subcommand)]
pub enum Command {
    /// SIGReg forward + backward against the paper's trunk (8 × Linear 512 + LayerNorm).
    Sigreg(SigRegArgs),
}

#[derive(clap::Args)]
pub struct SigRegArgs {
    /// Batch sizes to time.
    #[arg(long, value_delimiter = ',', default_values_t = [128usize, 512])]
    batches: Vec<usize>,
    /// Embedding width D (= trunk width).
    #[arg(long, default_value_t = 512)]
    dim: usize,
    /// SIGReg slices K.
    #[arg(long, default_value_t = 16)]
    slices: usize,
    /// SIGReg points T.
    #[arg(long, default_value_t = 8)]
    points: usize,
    /// Measured rounds (medians are reported).
    #[arg(long, default_value_t = 30)]
    rounds: usize,
    /// Unmeasured warm-up rounds.
    #[arg(long, default_value_t = 5)]
    warmup: usize,
    /// Compute backend: flex, cuda or wgpu (those compiled in).
    #[arg(long)]
    backend: Option<BackendChoice>,
    /// Print JSON rows instead of a table.
    #[arg(long)]
    json: bool,
}

pub fn run(cmd: Command) -> Result<()> {
    match cmd {
        Command::Sigreg(a) => {
            let backend = a
                .backend
                .or_else(BackendChoice::preferred)
                .ok_or_else(|| anyhow!("this build has no compute backend"))?;
            let device = backend.device(true).map_err(|e| anyhow!(e))?;
            let sigreg = SigRegConfig {
                slices: a.slices,
                points: a.points,
                ..Default::default()
            };
            let trunk = MlpTrunkConfig {
                width: a.dim,
                ..Default::default()
            };
            let rows =
                isorl_lab::bench::sigreg(&device, &sigreg, &trunk, &a.batches, a.rounds, a.warmup)
                    .map_err(|e| anyhow!(e))?;
            if a.json {
                println!("{}", serde_json::to_string_pretty(&rows)?);
            } else {
                println!("SIGReg (K = {}, T = {}) vs trunk (8 × Linear {} + LayerNorm), forward + backward, backend {backend}, medians of {} rounds", a.slices, a.points, a.dim, a.rounds);
                println!(
                    "{:>6} {:>12} {:>12} {:>18} {:>10} {:>10}",
                    "batch", "sigreg ms", "trunk ms", "trunk+sigreg ms", "share", "overhead"
                );
                for r in rows {
                    println!(
                        "{:>6} {:>12.3} {:>12.3} {:>18.3} {:>9.2}% {:>9.2}%",
                        r.batch,
                        r.sigreg_ms,
                        r.trunk_ms,
                        r.trunk_with_sigreg_ms,
                        100.0 * r.sigreg_share,
                        100.0 * r.overhead
                    );
                }
            }
            Ok(())
        }
    }
}
