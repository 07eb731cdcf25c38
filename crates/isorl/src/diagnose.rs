//! `isorl diagnose FILE`: every docs/algorithms.md §3 diagnostic of a 2-D `.npy` / `.csv` matrix.

use std::path::PathBuf;

use anyhow::Result;
use isorl_geometry::{Diagnostics, Embeddings, Flavour, Parts, SigRegConfig, Target};
use isorl_lab::matrix_file::read_matrix;

#[derive(clap::Args)]
pub struct Args {
    /// A 2-D array, one sample per row: `.npy` (float32/float64, C order) or `.csv`.
    file: PathBuf,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    json: bool,
    /// SIGReg: number of random slices K.
    #[arg(long, default_value_t = 16, value_name = "K")]
    slices: usize,
    /// SIGReg: number of frequencies T.
    #[arg(long, default_value_t = 8, value_name = "T")]
    points: usize,
    /// SIGReg: largest frequency of the grid.
    #[arg(long, default_value_t = 5.0, value_name = "X")]
    t_max: f64,
    /// SIGReg target distribution: gaussian, laplace or logistic.
    #[arg(long, default_value = "gaussian", value_name = "NAME")]
    target: Target,
    /// SIGReg parts counted in `sigreg`: both, real or imaginary.
    #[arg(long, default_value = "both", value_name = "NAME")]
    parts: Parts,
    /// SIGReg flavour: paper, or lejepa (Epps–Pulley weights; needs an odd --points).
    #[arg(long, default_value = "paper", value_name = "NAME")]
    flavour: Flavour,
    /// Seed of the SIGReg projection directions.
    #[arg(long, default_value_t = 0, value_name = "S")]
    seed: u64,
}

pub fn run(args: Args) -> Result<()> {
    let config = SigRegConfig {
        slices: args.slices,
        points: args.points,
        t_max: args.t_max,
        target: args.target,
        parts: args.parts,
        flavour: args.flavour,
    };
    let sigreg = config.build(args.seed)?;
    let m = read_matrix(&args.file, 2)?;
    let phi = Embeddings::new(m.rows, m.cols, m.data)?;
    let d = Diagnostics::compute(&phi, &sigreg, 0)
        .map_err(|e| anyhow::anyhow!("'{}': {e}", args.file.display()))?;
    if !d.sigreg.is_finite() {
        anyhow::bail!(
            "'{}': SIGReg is not a finite number for these values; rescale the embeddings",
            args.file.display()
        );
    }
    if args.json {
        println!("{}", serde_json::to_string(&d)?);
    } else {
        print!("{}", table(&args.file, &config, &d));
    }
    Ok(())
}

fn table(file: &std::path::Path, c: &SigRegConfig, d: &Diagnostics) -> String {
    let pct = |x: f64| format!("{:.1} %", 100.0 * x);
    let rows: Vec<(&str, String, &str)> = vec![
        ("samples × dim", format!("{} × {}", d.samples, d.dim), ""),
        (
            "SIGReg",
            format!("{:.6}", d.sigreg),
            "distance to the target's characteristic function",
        ),
        ("  real part", format!("{:.6}", d.sigreg_real), ""),
        (
            "  imaginary part",
            format!("{:.6}", d.sigreg_imag),
            "asymmetry",
        ),
        (
            "  N(0, I) reference",
            format!("{:.6}", 0.847 / d.samples as f64),
            "≈ 0.847 / N (paper flavour, gaussian, T = 8)",
        ),
        ("srank (99 %)", d.srank.to_string(), "singular values"),
        (
            "effective rank",
            format!("{:.2}", d.effective_rank),
            "exp entropy of σ / Σσ",
        ),
        (
            "feature rank",
            format!("{:.2}", d.feature_rank),
            "exp entropy of eig(ΦᵀΦ/N)",
        ),
        (
            "eigenvalue entropy",
            format!("{:.4}", d.eigenvalue_entropy),
            "",
        ),
        (
            "PCA rank (99 %)",
            d.pca_rank.to_string(),
            "squared singular values",
        ),
        (
            "condition number",
            format!("{:.4e}", d.condition_number),
            "centred covariance",
        ),
        (
            "PC1 / PC2 variance",
            format!("{} / {}", pct(d.pc1_variance), pct(d.pc2_variance)),
            "centred",
        ),
        (
            "dormant (τ = 0)",
            pct(d.dormant_fraction),
            "columns as post-ReLU units",
        ),
        (
            "dormant (τ = 0.025)",
            pct(d.dormant_fraction_tau_0_025),
            "Sokar et al.",
        ),
        ("dormant (τ = 0.1)", pct(d.dormant_fraction_tau_0_1), ""),
    ];
    let mut out = format!(
        "{}\nSIGReg: K = {}, T = {}, t_max = {}, target = {}, parts = {}, flavour = {}\n\n",
        file.display(),
        c.slices,
        c.points,
        c.t_max,
        c.target,
        c.parts,
        c.flavour
    );
    for (name, value, note) in rows {
        out.push_str(&format!("  {name:<22} {value:>20}   {note}\n"));
    }
    out
}
