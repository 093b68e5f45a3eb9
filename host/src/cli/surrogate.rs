//! `sapo surrogate`: fit the linear surrogate `U` from the data set's finite-element runs
//! (`fit`), or describe a problem source, the data set or the built-in fuselage model (`info`).
//!
//! Both print plain text; `--out` writes the surrogate file (`U` column-major with its bounds
//! and plant fingerprint, format `sapo-surrogate/1`, [`crate::data::surrogate_file`]) that
//! `--surrogate FILE` of the other subcommands reads.

use crate::builtin::{self, BuiltinConfig, RingModel};
use crate::data::FitReport;
use crate::problem::{Instance, Metrics, Split, Surrogate};
use std::path::{Path, PathBuf};

/// Subcommands.
#[derive(clap::Subcommand, Debug)]
pub enum Command {
    /// Fit U (n x m) by least squares `y = X U^T` on fea/X_train.csv, fea/y_train.csv and report
    /// the relative error on the training and the held-out test runs.
    Fit(FitArgs),
    /// Describe a problem: U's size and magnitudes, the shapes and the pairs' initial gaps.
    /// Without --data, the built-in fuselage model.
    Info(InfoArgs),
}

/// Options of `sapo surrogate fit`.
#[derive(clap::Args, Debug)]
pub struct FitArgs {
    /// Data set directory (default: env SAPO_DATA, else ../shared/data/lutz2024).
    #[arg(long, value_name = "DIR")]
    pub data: Option<PathBuf>,
    /// Write the fitted surrogate (format sapo-surrogate/1: U column-major, bounds, plant
    /// fingerprint) to this file, for --surrogate FILE of the other subcommands.
    #[arg(long, value_name = "FILE.json")]
    pub out: Option<PathBuf>,
}

/// Options of `sapo surrogate info`.
#[derive(clap::Args, Debug)]
pub struct InfoArgs {
    /// Data set directory; without it the built-in fuselage model is described.
    #[arg(long, value_name = "DIR")]
    pub data: Option<PathBuf>,
    /// Seed of the built-in model's shape generator (refused with --data).
    #[arg(long, default_value_t = 2024, conflicts_with = "data")]
    pub model_seed: u64,
    /// Measurement nodes of the built-in model (n = 2 x nodes; refused with --data, whose
    /// node count is its own).
    #[arg(long, default_value_t = crate::data::NODES, conflicts_with = "data")]
    pub nodes: usize,
    /// Write the surrogate file (format sapo-surrogate/1) to this file.
    #[arg(long, value_name = "FILE.json")]
    pub out: Option<PathBuf>,
}

/// Runs the subcommand.
pub fn run(c: Command) -> anyhow::Result<()> {
    let out = match &c {
        Command::Fit(a) => &a.out,
        Command::Info(a) => &a.out,
    };
    crate::output::check_outputs(&[(out.as_deref(), "--out")])?;
    match c {
        Command::Fit(a) => fit(&a),
        Command::Info(a) => info(&a),
    }
}

fn fit(a: &FitArgs) -> anyhow::Result<()> {
    let dir = a.data.clone().unwrap_or_else(crate::data::default_data_dir);
    let (surrogate, r) = crate::data::fit_surrogate(&dir)?;
    println!("data set: {}", dir.display());
    println!(
        "fit: {} training rows, {} test rows; U is {} x {} (n x m)",
        r.train_rows, r.test_rows, r.n, r.m
    );
    println!(
        "relative error ||X U^T - y||_F / ||y||_F: train {:.3e}, test {:.3e}",
        r.train_rel_err, r.test_rel_err
    );
    println!(
        "column norms {:.4e} .. {:.4e} in/lbf, max |U_ij| {:.4e} in/lbf, min/max |R_ii| {:.3e}",
        r.col_norm_min, r.col_norm_max, r.max_abs, r.r_diag_ratio
    );
    println!(
        "bounds: {} .. {} lbf per actuator",
        min(&surrogate.lo),
        max(&surrogate.hi)
    );
    if let Some(out) = &a.out {
        write_file(out, &surrogate, Some(&r))?;
    }
    Ok(())
}

fn info(a: &InfoArgs) -> anyhow::Result<()> {
    let inst = match &a.data {
        Some(dir) => {
            println!("source: data set {}", dir.display());
            crate::data::load_dataset(dir, None)?
        }
        None => {
            let cfg = BuiltinConfig {
                seed: a.model_seed,
                nodes: a.nodes,
                ..Default::default()
            };
            println!(
                "source: built-in fuselage model (seed {}, {} nodes)",
                cfg.seed, cfg.nodes
            );
            let model = RingModel::new(&cfg)?;
            let c = model.radial_compliance();
            let m = model.station_nodes().len();
            let diag: Vec<f64> = (0..m).map(|j| c[j * m + j]).collect();
            println!(
                "station self-compliance (outward per outward lbf): {:.3e} .. {:.3e} in/lbf",
                min(&diag),
                max(&diag)
            );
            builtin::instance(&cfg)?
        }
    };
    describe(&inst);
    if let Some(out) = &a.out {
        write_file(out, &inst.surrogate, None)?;
    }
    Ok(())
}

fn min(v: &[f64]) -> f64 {
    v.iter().copied().fold(f64::INFINITY, f64::min)
}

fn max(v: &[f64]) -> f64 {
    v.iter().copied().fold(f64::NEG_INFINITY, f64::max)
}

/// Prints the surrogate's and the pairs' figures.
fn describe(inst: &Instance) {
    let s = &inst.surrogate;
    let norms: Vec<f64> = (0..s.m)
        .map(|j| s.column(j).iter().map(|x| x * x).sum::<f64>().sqrt())
        .collect();
    let max_abs = s.u.iter().fold(0.0f64, |acc, x| acc.max(x.abs()));
    println!(
        "U: {} x {} (n x m), bounds {} .. {} lbf",
        s.n,
        s.m,
        min(&s.lo),
        max(&s.hi)
    );
    println!(
        "column norms {:.4e} .. {:.4e} in/lbf, max |U_ij| {:.4e} in/lbf",
        min(&norms),
        max(&norms),
        max_abs
    );
    println!(
        "shapes: {} train, {} test",
        inst.shapes_of(Split::Train).len(),
        inst.shapes_of(Split::Test).len()
    );
    for split in [Split::Train, Split::Test] {
        let pairs = inst.pairs_of(Some(split));
        if pairs.is_empty() {
            continue;
        }
        let metrics: Vec<Metrics> = pairs.iter().map(|p| Metrics::of(&p.psi)).collect();
        let k = metrics.len() as f64;
        println!(
            "{split} pairs: {}, mean initial MG {:.4}, RMSG {:.4}, max node distance {:.4}",
            pairs.len(),
            metrics.iter().map(|m| m.mg).sum::<f64>() / k,
            metrics.iter().map(|m| m.rmsg).sum::<f64>() / k,
            metrics.iter().map(|m| m.max_node).sum::<f64>() / k,
        );
    }
}

/// Writes the surrogate file (format `sapo-surrogate/1`, [`crate::data::surrogate_file`]).
fn write_file(path: &Path, s: &Surrogate, fit: Option<&FitReport>) -> anyhow::Result<()> {
    crate::data::surrogate_file::write(path, s, fit)?;
    println!("wrote {}", path.display());
    Ok(())
}
