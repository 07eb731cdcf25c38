//! `isorl landscape`: the task loss's Hessian spectrum at a saved checkpoint.

use std::path::PathBuf;

use anyhow::{anyhow, Result};
use isorl_agents::agent::LandscapeRequest;
use isorl_agents::landscape::{HessianSettings, ParamGroup};
use isorl_lab::train::runner;

/// λ_max, λ_min, the condition number |λ_max|/|λ_min| and the trace of the task loss's
/// Hessian (PQN's TD loss with its targets fixed, or discrete PPO's clipped loss; the
/// regularizer left out, as the paper's code measures it) at a run's checkpoint, on one
/// minibatch of the rollout that follows it. Exact Hessian-vector products on the CPU fast
/// path (MLP, MinAtar and residual networks); see docs/algorithms.md §9.
#[derive(clap::Args)]
pub struct Args {
    /// A run folder.
    dir: PathBuf,
    /// A checkpoint file [default: the folder's newest].
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// The parameters the Hessian is taken over: encoder, trunk, head or all.
    #[arg(long, default_value = "all")]
    group: String,
    /// Power iterations for λ_max (and inverse iterations for λ_min).
    #[arg(long, default_value_t = 20)]
    power_iters: usize,
    /// Conjugate-gradient steps per inverse-iteration solve (at most).
    #[arg(long, default_value_t = 50)]
    cg_iters: usize,
    /// Rademacher probes of the trace estimate.
    #[arg(long, default_value_t = 50)]
    probes: usize,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

pub fn run(args: Args) -> Result<()> {
    let group = ParamGroup::parse(&args.group).map_err(|e| anyhow!("--group: {e}"))?;
    for (flag, v) in [
        ("--power-iters", args.power_iters),
        ("--cg-iters", args.cg_iters),
        ("--probes", args.probes),
    ] {
        if v == 0 || v > 10_000 {
            return Err(anyhow!("{flag} {v}: must be between 1 and 10000"));
        }
    }
    let request = LandscapeRequest {
        group,
        settings: HessianSettings {
            power_iters: args.power_iters,
            cg_iters: args.cg_iters,
            trace_probes: args.probes,
            ..HessianSettings::default()
        },
    };
    let started = std::time::Instant::now();
    let (config, path, r) =
        runner::landscape_of_checkpoint(&args.dir, args.checkpoint.as_deref(), &request)
            .map_err(|e| anyhow!(e))?;
    let seconds = started.elapsed().as_secs_f64();
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "checkpoint": path.display().to_string(),
                "env": config.env,
                "group": group.name(),
                "params": r.dim,
                "lambda_max": r.lambda_max,
                "lambda_min": r.lambda_min,
                "condition": r.condition,
                "trace": r.trace,
                "trace_se": r.trace_se,
                "hvps": r.hvps,
                "seconds": seconds,
            })
        );
    } else {
        println!(
            "{} ({}, {} parameters of group {}):",
            path.display(),
            config.env,
            r.dim,
            group.name()
        );
        println!("  λ_max      {:>14.6e}", r.lambda_max);
        println!("  λ_min      {:>14.6e}", r.lambda_min);
        println!(
            "  condition  {:>14.6e}  (|λ_max| / max(|λ_min|, 1e-3))",
            r.condition
        );
        println!(
            "  trace      {:>14.6e}  ± {:.2e} (standard error)",
            r.trace, r.trace_se
        );
        println!("  {} Hessian-vector products in {seconds:.2} s", r.hvps);
    }
    Ok(())
}
