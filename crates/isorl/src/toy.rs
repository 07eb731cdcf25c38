//! `isorl toy tracking` and `isorl toy divergence`: the paper's toy linear-tracking evidence.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{anyhow, Result};
use isorl_lab::toy::{self, DivergenceConfig, FeatureDistribution, TrackingConfig};

#[derive(clap::Subcommand)]
pub enum Command {
    /// SGD on a linear model tracking w*_1 → w*_2 → w*_3 under Gaussian / Laplace features of
    /// condition number κ: writes tracking.csv, summary.csv, summary.md and PNG figures.
    Tracking(TrackingArgs),
    /// The divergent-direction study: error started at −β v_d, target drifting along v_d:
    /// writes divergence.csv and divergence.png.
    Divergence(DivergenceArgs),
}

#[derive(clap::Args)]
pub struct TrackingArgs {
    /// Output folder.
    #[arg(long, default_value = "runs/toy")]
    out: PathBuf,
    /// Feature distributions.
    #[arg(long, value_delimiter = ',', num_args = 1.., default_values_t = [FeatureDistribution::Gaussian, FeatureDistribution::Laplace])]
    distributions: Vec<FeatureDistribution>,
    /// Condition numbers κ of the feature covariance (trace fixed at d).
    #[arg(long, value_delimiter = ',', num_args = 1.., default_values_t = [1.0, 10.0, 100.0])]
    pub(crate) kappas: Vec<f64>,
    /// Dimensions d.
    #[arg(long, value_delimiter = ',', num_args = 1.., default_values_t = [2usize, 8, 32])]
    pub(crate) dims: Vec<usize>,
    /// Seeds.
    #[arg(long, value_delimiter = ',', num_args = 1.., default_values_t = [0u64, 1, 2])]
    pub(crate) seeds: Vec<u64>,
    /// SGD step size on ½ mean (wᵀφ − y)² [default: calibrated per d, see --increase-rate].
    #[arg(long)]
    lr: Option<f64>,
    /// With the calibrated step: the fraction of steps on which the isotropic Gaussian's
    /// update can grow the error (η λ_max(Ĉ) > 2).
    #[arg(long, default_value_t = 0.02)]
    increase_rate: f64,
    /// Samples per SGD step: a number, or `d` for one per dimension.
    #[arg(long, default_value = "1", value_parser = parse_batch)]
    batch: BatchArg,
    /// Total steps.
    #[arg(long, default_value_t = 1500)]
    steps: usize,
    /// Steps at which the target switches.
    #[arg(long, value_delimiter = ',', num_args = 1.., default_values_t = [500usize, 1000])]
    switches: Vec<usize>,
    /// ‖e_t‖ at or below this counts as re-converged.
    #[arg(long, default_value_t = 0.01)]
    tolerance: f64,
    /// Skip the PNG figures.
    #[arg(long)]
    no_plots: bool,
    /// Print the summary as a JSON array (one object per case) instead of a table.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
pub struct DivergenceArgs {
    /// Output folder.
    #[arg(long, default_value = "runs/toy")]
    out: PathBuf,
    /// Condition numbers κ.
    #[arg(long, value_delimiter = ',', num_args = 1.., default_values_t = [1.0, 5.0, 10.0, 100.0])]
    pub(crate) kappas: Vec<f64>,
    /// Error magnitudes β (the error starts at −β v_d).
    #[arg(long, value_delimiter = ',', num_args = 1.., default_values_t = [0.5, 1.0, 2.5, 5.0])]
    betas: Vec<f64>,
    /// Fraction of β the target moves along v_d at every step.
    #[arg(long, default_value_t = 0.05)]
    drift: f64,
    /// Dimension d.
    #[arg(long, default_value_t = 2)]
    dim: usize,
    /// Seeds (curves are averaged over them).
    #[arg(long, value_delimiter = ',', num_args = 1.., default_values_t = [0u64, 1, 2])]
    pub(crate) seeds: Vec<u64>,
    /// SGD step size.
    #[arg(long, default_value_t = 0.4)]
    lr: f64,
    /// Samples per SGD step [default: d].
    #[arg(long)]
    batch: Option<usize>,
    /// Steps.
    #[arg(long, default_value_t = 300)]
    steps: usize,
    /// Skip the PNG figure.
    #[arg(long)]
    no_plots: bool,
    /// Print the summary as JSON.
    #[arg(long)]
    json: bool,
}

/// `--batch`: a sample count, or `None` for `d`.
#[derive(Debug, Clone, Copy)]
pub struct BatchArg(Option<usize>);

fn parse_batch(s: &str) -> Result<BatchArg, String> {
    if s == "d" {
        return Ok(BatchArg(None));
    }
    s.parse::<usize>()
        .map(|n| BatchArg(Some(n)))
        .map_err(|_| format!("'{s}' is neither a sample count nor `d`"))
}

pub fn run(cmd: Command) -> Result<()> {
    let start = Instant::now();
    match cmd {
        Command::Tracking(a) => {
            let cfg = TrackingConfig {
                distributions: a.distributions,
                kappas: a.kappas,
                dims: a.dims,
                seeds: a.seeds,
                lr: a.lr,
                increase_rate: a.increase_rate,
                batch: a.batch.0,
                steps: a.steps,
                switches: a.switches,
                tolerance: a.tolerance,
            };
            let out = toy::run_tracking_study(&cfg, &a.out, !a.no_plots).map_err(|e| anyhow!(e))?;
            if a.json {
                println!("{}", serde_json::to_string_pretty(&out.summary)?);
            } else {
                let md = std::fs::read_to_string(a.out.join("summary.md"))?;
                // The seed-averaged table is the first part of summary.md.
                print!("{}", md.split("\n## Every case").next().unwrap_or(&md));
                eprintln!(
                    "\nwrote {} files to {} in {:.1} s",
                    out.files.len(),
                    a.out.display(),
                    start.elapsed().as_secs_f64()
                );
            }
        }
        Command::Divergence(a) => {
            let cfg = DivergenceConfig {
                kappas: a.kappas,
                betas: a.betas,
                drift: a.drift,
                dim: a.dim,
                seeds: a.seeds,
                lr: a.lr,
                batch: a.batch,
                steps: a.steps,
            };
            let out =
                toy::run_divergence_study(&cfg, &a.out, !a.no_plots).map_err(|e| anyhow!(e))?;
            if a.json {
                println!("{}", serde_json::to_string_pretty(&out.summary)?);
            } else {
                println!(
                    "{:>8} {:>8} {:>12} {:>12} {:>12}",
                    "kappa", "beta", "‖e_0‖", "final ‖e‖", "max ‖e‖"
                );
                for s in &out.summary {
                    println!(
                        "{:>8} {:>8} {:>12.4} {:>12.4} {:>12.4}",
                        s.kappa, s.beta, s.initial_error, s.final_error, s.max_error
                    );
                }
                eprintln!(
                    "\nwrote {} files to {} in {:.1} s",
                    out.files.len(),
                    a.out.display(),
                    start.elapsed().as_secs_f64()
                );
            }
        }
    }
    Ok(())
}
