//! Makes a new incoming fuselage shape outside any data set: a given shape (`(nodes, 2)`
//! float64 `.npy`, `(y, z)` per node in inches) plus a smooth radial deviation
//! `a cos(k theta + phase)` along each node's direction from the section's centre, written as
//! a new `.npy` that `sapo eval --pairs` can name (README, "Your own fuselage").
//!
//! ```text
//! cargo run --release -p sapo --example perturb_shape -- FROM.npy OUT.npy [AMPLITUDE_IN] [WAVES] [PHASE_DEG]
//! ```
//! Defaults: 0.05 in, 3 waves, phase 0. The result is read back with the data set's own reader
//! (shape, finiteness, magnitude limits) before the command reports success.

use sapo::data::npy;
use std::path::PathBuf;
use std::process::ExitCode;

fn run() -> Result<String, String> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let usage = "usage: perturb_shape FROM.npy OUT.npy [AMPLITUDE_IN] [WAVES] [PHASE_DEG]";
    let (Some(from), Some(out)) = (args.first(), args.get(1)) else {
        return Err(usage.into());
    };
    let num = |i: usize, default: f64, name: &str| -> Result<f64, String> {
        match args.get(i) {
            None => Ok(default),
            Some(s) => s
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| format!("{name} `{s}` is not a finite number; {usage}")),
        }
    };
    let (amplitude, waves, phase) = (
        num(2, 0.05, "AMPLITUDE_IN")?,
        num(3, 3.0, "WAVES")?,
        num(4, 0.0, "PHASE_DEG")?.to_radians(),
    );
    let (from, out) = (PathBuf::from(from), PathBuf::from(out));
    // The node count is the file's own: read its header's shape by trying the reader.
    let bytes = std::fs::read(&from).map_err(|e| format!("{}: {e}", from.display()))?;
    let nodes = (1..=sapo_core::N_MAX / 2)
        .find(|&k| npy::parse_f64_matrix(&from, &bytes, k, 2).is_ok())
        .ok_or_else(|| format!("{}: not a (nodes, 2) float64 .npy shape", from.display()))?;
    let coords = npy::parse_f64_matrix(&from, &bytes, nodes, 2).map_err(|e| e.to_string())?;
    let mut new = coords.clone();
    for (i, p) in coords.chunks_exact(2).enumerate() {
        let (y, z) = (p[0], p[1]);
        let r = y.hypot(z);
        if r == 0.0 {
            return Err(format!("{}: node {i} is at the centre", from.display()));
        }
        let d = amplitude * (waves * z.atan2(y) + phase).cos();
        new[2 * i] = y + d * y / r;
        new[2 * i + 1] = z + d * z / r;
    }
    npy::write_f64_matrix(&out, nodes, 2, &new).map_err(|e| e.to_string())?;
    let shape =
        sapo::data::load_shape(&out, nodes, sapo::Split::Test).map_err(|e| e.to_string())?;
    let dev = shape
        .coords
        .iter()
        .zip(&coords)
        .fold(0.0f64, |a, (n, o)| a.max((n - o).abs()));
    Ok(format!(
        "wrote {} ({nodes} nodes): {} plus {amplitude} in x cos({waves} theta + {:.1} deg), largest coordinate change {dev:.4} in",
        out.display(),
        from.display(),
        phase.to_degrees()
    ))
}

fn main() -> ExitCode {
    match run() {
        Ok(msg) => {
            println!("{msg}");
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("perturb_shape: {e}");
            ExitCode::from(2)
        }
    }
}
