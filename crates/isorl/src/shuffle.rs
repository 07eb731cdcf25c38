//! `isorl shuffle-labels`: the paper's non-stationary classification study.

use std::path::PathBuf;

use anyhow::{anyhow, Result};
use isorl_agents::optim::OptimizerKind;
use isorl_agents::trainable::Engine;
use isorl_lab::data::{self, DatasetKind};
use isorl_lab::shuffle::study::{run_study, Method, StudyPlan};
use isorl_lab::shuffle::ShuffleConfig;

#[derive(clap::Args)]
pub struct Args {
    /// Dataset [default: the preset's: fashion-mnist for small, cifar10 for paper].
    #[arg(long)]
    dataset: Option<DatasetKind>,
    /// Folder of the data files [default for fashion-mnist: /usr/share/datasets/fashion-mnist,
    /// where Debian's dataset-fashion-mnist puts them; cifar10 needs it].
    #[arg(long, value_name = "DIR")]
    data: Option<PathBuf>,
    /// `small` (a few minutes a run on 2 cores) or `paper` (docs/algorithms.md §6's sizes).
    #[arg(long, default_value = "small", conflicts_with = "config")]
    preset: String,
    /// A TOML study config instead of a preset (a study folder's config.toml works).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Optimizer [default: the preset's, Adam].
    #[arg(long, value_parser = parse_optimizer)]
    optimizer: Option<OptimizerKind>,
    /// λ_sig. Alone: the one method run (0 = baseline) [default: 0]. With --compare: the
    /// sigreg arm's [default: the preset's, 1.0].
    #[arg(long, value_name = "λ")]
    sigreg: Option<f64>,
    /// Seeds per method (seeds 1..=N).
    #[arg(long, default_value_t = 3)]
    seeds: u64,
    /// Run the baseline (λ_sig = 0) and SIGReg over the same seeds, and compare them.
    #[arg(long)]
    compare: bool,
    /// Output folder.
    #[arg(long, default_value = "runs/shuffle-labels")]
    out: PathBuf,
    /// Runs trained at once [default: the number of cores].
    #[arg(long)]
    threads: Option<usize>,
    /// Training images (the first N).
    #[arg(long)]
    images: Option<usize>,
    /// Number of phases (label sets).
    #[arg(long)]
    phases: Option<usize>,
    /// Epochs per phase.
    #[arg(long)]
    epochs_per_phase: Option<usize>,
    /// Learning rate.
    #[arg(long)]
    lr: Option<f64>,
    /// Minibatch size.
    #[arg(long)]
    batch_size: Option<usize>,
    /// Compute backend: flex (CPU), cuda or wgpu, those compiled in [default: the config's,
    /// flex].
    #[arg(long)]
    backend: Option<String>,
    /// Engine: auto (the CPU fast path on flex, burn on a GPU backend), host or burn
    /// [default: the config's, auto].
    #[arg(long, value_parser = parse_engine)]
    engine: Option<Engine>,
    /// Skip the PNG figure.
    #[arg(long)]
    no_plots: bool,
    /// No progress bar or lines.
    #[arg(long, short)]
    quiet: bool,
}

fn parse_engine(s: &str) -> Result<Engine, String> {
    match s.to_ascii_lowercase().as_str() {
        "auto" => Ok(Engine::Auto),
        "host" => Ok(Engine::Host),
        "burn" => Ok(Engine::Burn),
        _ => Err(format!("unknown engine '{s}'; expected auto, host or burn")),
    }
}

fn parse_optimizer(s: &str) -> Result<OptimizerKind, String> {
    match s.to_ascii_lowercase().as_str() {
        "adam" => Ok(OptimizerKind::Adam),
        "radam" => Ok(OptimizerKind::Radam),
        "kron" => Ok(OptimizerKind::Kron),
        _ => Err(format!(
            "unknown optimizer '{s}'; expected adam, radam or kron"
        )),
    }
}

pub fn run(args: Args) -> Result<()> {
    let (mut config, preset) = match &args.config {
        Some(path) => (
            ShuffleConfig::from_file(path).map_err(|e| anyhow!(e))?,
            path.display().to_string(),
        ),
        None => (
            ShuffleConfig::preset(&args.preset).map_err(|e| anyhow!(e))?,
            args.preset.clone(),
        ),
    };
    if let Some(d) = args.dataset {
        if d != config.dataset {
            config.dataset = d;
            config.data_dir = None;
        }
    }
    if let Some(dir) = &args.data {
        config.data_dir = Some(dir.clone());
    }
    if let Some(k) = args.optimizer {
        config.optimizer.kind = k;
    }
    if let Some(v) = args.images {
        config.images = v;
    }
    if let Some(v) = args.phases {
        config.phases = v;
    }
    if let Some(v) = args.epochs_per_phase {
        config.epochs_per_phase = v;
    }
    if let Some(v) = args.lr {
        config.lr = v;
    }
    if let Some(v) = args.batch_size {
        config.batch_size = v;
    }
    if let Some(v) = &args.backend {
        config.backend = v.clone();
    }
    if let Some(v) = args.engine {
        config.engine = v;
    }
    // The config written with the study says the λ_sig that ran: --sigreg's, else the
    // preset's for --compare and 0 (the baseline) for a single method.
    match (args.sigreg, args.compare) {
        (Some(l), _) => config.sigreg_coef = l,
        (None, false) => config.sigreg_coef = 0.0,
        (None, true) => {}
    }
    config
        .validate()
        .map_err(|e| anyhow!(e.replace("sigreg_coef", "--sigreg (sigreg_coef)")))?;
    let methods = if args.compare {
        if config.sigreg_coef == 0.0 {
            return Err(anyhow!(
                "--compare needs a positive λ_sig for the sigreg arm (--sigreg)"
            ));
        }
        vec![Method::for_coef(0.0), Method::for_coef(config.sigreg_coef)]
    } else {
        vec![Method::for_coef(config.sigreg_coef)]
    };
    let data = data::load(config.dataset, config.data_dir.as_deref()).map_err(|e| anyhow!(e))?;
    let threads = args.threads.unwrap_or_else(|| {
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
    });
    let plan = StudyPlan {
        config,
        preset,
        methods,
        seeds: args.seeds,
        threads,
        plots: !args.no_plots,
        quiet: args.quiet,
    };
    let summary = run_study(&plan, &data, &args.out).map_err(|e| anyhow!(e))?;
    if !args.quiet {
        let table = std::fs::read_to_string(args.out.join("table.md")).unwrap_or_default();
        println!("{table}");
        println!(
            "{} run(s) in {:.0} s; results in {}",
            summary.methods.len() * summary.seeds,
            summary.wall_seconds,
            args.out.display()
        );
    }
    Ok(())
}
