//! `sapo export`: a trained agent (or a seeded stand-in) as the controller's quantised weight
//! blob (int8 weights, int16 activations; `weights.bin`, format `SAPQ` in `sapo_core::model::blob`),
//! optionally with the surrogate blob (`surrogate.bin`, `SAPU`) and the quantisation cost on
//! the test pairs.
//!
//! ```text
//! sapo export --agent runs/agent.safetensors --out weights.bin --report
//! sapo export --seeded 1 --out firmware/model/weights.bin --surrogate-out firmware/model/surrogate.bin
//! ```
//!
//! The second line is how the committed firmware artefacts are made (built-in model, seed
//! 2024; a seeded network of the real architecture until a trained agent replaces it). The
//! output is deterministic: `host/tests/export_firmware_model.rs` regenerates it and compares
//! bytes.

use crate::agent::{export_blob, quant_cost, surrogate_blob, FloatNet, Rounding};
use crate::args::DataArgs;
use crate::rl::net::Features as FeatureArg;
use crate::Split;
use anyhow::Context;
use sapo_core::model::blob::parse_qnet;
use std::path::PathBuf;

/// Export an agent for the controller.
#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(flatten)]
    data: DataArgs,
    /// Checkpoint to export (safetensors with the JSON sidecar FILE.json).
    #[arg(
        long,
        value_name = "FILE",
        required_unless_present = "seeded",
        conflicts_with = "seeded"
    )]
    agent: Option<PathBuf>,
    /// Export a seeded random network of the controller's architecture instead (bring-up, tests).
    #[arg(long, value_name = "SEED")]
    seeded: Option<u64>,
    /// Feature variant of the seeded network.
    #[arg(long, value_enum, default_value_t = FeatureArg::Paper, requires = "seeded")]
    features: FeatureArg,
    /// Hidden width of the seeded network.
    #[arg(long, default_value_t = 64, requires = "seeded")]
    hidden: usize,
    /// Where to write the weight blob.
    #[arg(long, value_name = "FILE")]
    out: Option<PathBuf>,
    /// Also write the surrogate blob (U as f32 and the force bounds) here.
    #[arg(long, value_name = "FILE")]
    surrogate_out: Option<PathBuf>,
    /// Calibration states (episodes of the f32 agent on training pairings).
    #[arg(long, value_name = "N", default_value_t = crate::agent::CALIBRATION_STATES)]
    calib_states: usize,
    /// How the int8 codes are chosen: GPTQ with the head folded into layer 2 and every
    /// layer-2 channel split into two int8 channels (default), the same without the split, or
    /// each weight to its nearest code.
    #[arg(long, value_enum, default_value_t = Rounding::default())]
    rounding: Rounding,
    /// Report the quantisation cost (quantised vs f32 agent) on the test pairs.
    #[arg(long)]
    report: bool,
    /// Actuators per episode for the report (default: the agent's).
    #[arg(long, short = 'M', value_name = "M")]
    actuators: Option<u8>,
    /// Also report with the LP check of the K best candidates per step (both agents); the
    /// report is of the plain policy (K = 1) without it.
    #[arg(long, value_name = "K", requires = "report")]
    check_top: Option<u8>,
    /// Write the report as JSON with its provenance (`-`: standard output, the report then
    /// goes to standard error).
    #[arg(long, value_name = "FILE", requires = "report")]
    json: Option<PathBuf>,
    /// Export an agent for a plant other than the one it was trained on (its sidecar's
    /// plant fingerprint differs from the data given): a warning instead of an error.
    #[arg(long, requires = "agent")]
    allow_other_plant: bool,
}

/// Runs the subcommand.
pub fn run(args: Args) -> anyhow::Result<()> {
    // With `--json -` the JSON is the result on standard output and the report goes to stderr.
    let to_stderr = args.json.as_deref().is_some_and(crate::output::is_stdout);
    if args.out.is_none() && args.surrogate_out.is_none() && !args.report {
        return Err(crate::Error::Input(
            "nothing to do: give --out, --surrogate-out or --report".into(),
        )
        .into());
    }
    crate::output::check_outputs(&[
        (args.out.as_deref(), "--out"),
        (args.surrogate_out.as_deref(), "--surrogate-out"),
        (args.json.as_deref(), "--json"),
    ])?;
    let inst = args.data.load_for_training()?;
    let s = &inst.surrogate;
    let net = match (&args.agent, args.seeded) {
        (Some(path), _) => {
            crate::binding::check_agent_plant(path, s, args.allow_other_plant)?;
            FloatNet::load(path)?
        }
        (None, Some(seed)) => {
            if args.hidden == 0 || args.hidden > sapo_core::net::qnet::H_MAX {
                return Err(crate::Error::Input(format!(
                    "--hidden must be in 1..={}",
                    sapo_core::net::qnet::H_MAX
                ))
                .into());
            }
            FloatNet::seeded(
                s.n,
                s.m,
                args.features.core(),
                (args.hidden, args.hidden),
                seed,
            )
        }
        (None, None) => {
            return Err(crate::Error::Input("give --agent FILE or --seeded SEED".into()).into())
        }
    };
    let train = inst.training_pairings();
    let exported = export_blob(&net, s, &train, args.calib_states, args.rounding)?;
    let blob = exported.blob;
    let q = parse_qnet(&blob).map_err(|e| anyhow::anyhow!("{e}"))?;
    let (h1, h2) = q.hidden();
    crate::report_line!(
        to_stderr,
        "network: n = {}, m = {}, features {}, {} -> {h1} -> {h2} -> 1; calibrated on {} rows",
        q.n(),
        q.m(),
        FeatureArg::of_core(q.features()).name(),
        q.in_dim(),
        exported.rows
    );
    if let Some(g) = exported.gains {
        crate::report_line!(to_stderr,
            "gptq rounding: layer output error {:.3}x (layer 1) and {:.3}x (layer 2) of nearest rounding's; head folded into layer 2 (weights +-1, exact); {}",
            g[0].gptq / g[0].nearest.max(f64::MIN_POSITIVE),
            g[1].gptq / g[1].nearest.max(f64::MIN_POSITIVE),
            match exported.layer2_split {
                1 => "layer 2 not split".to_string(),
                k => format!("layer 2 split into two int8 channels per channel (fineness {k})"),
            },
        );
    }
    let scales: Vec<String> = (0..q.features().blocks())
        .map(|b| format!("{:.3e}", q.input_scale(b)))
        .collect();
    crate::report_line!(
        to_stderr,
        "bound to plant {} (the surrogate exported for)",
        crate::binding::hex(crate::agent::plant_fingerprint(s)?)
    );
    crate::report_line!(
        to_stderr,
        "input scales per block [{}], hidden scales {:.3e} / {:.3e}",
        scales.join(", "),
        q.layers()[0].output_quant().0,
        q.layers()[1].output_quant().0
    );
    if let Some(out) = &args.out {
        std::fs::write(out, &blob).with_context(|| format!("writing {}", out.display()))?;
        crate::report_line!(to_stderr, "wrote {} ({} bytes)", out.display(), blob.len());
    }
    if let Some(out) = &args.surrogate_out {
        let sb = surrogate_blob(s)?;
        std::fs::write(out, &sb).with_context(|| format!("writing {}", out.display()))?;
        crate::report_line!(to_stderr, "wrote {} ({} bytes)", out.display(), sb.len());
    }
    if args.report {
        let pairs = inst.pairs_of(Some(Split::Test));
        let m = args.actuators.unwrap_or(net.actuators);
        if m == 0 || m as usize > s.m {
            return Err(crate::Error::Input(format!("--actuators must be in 1..={}", s.m)).into());
        }
        let mut reports = Vec::new();
        let ks: Vec<u8> = match args.check_top {
            Some(0) => {
                return Err(
                    crate::Error::Input("--check-top 0: K must be at least 1".into()).into(),
                )
            }
            Some(k) if k > 1 => vec![1, k],
            _ => vec![1],
        };
        for k in ks {
            let c = quant_cost(&net, &blob, s, &pairs, m, k)?;
            crate::report_line!(to_stderr,
                "quantisation cost on {} test pairs at M = {}, top-{}: argmax agreement {}/{} steps ({:.1} %), same sets {}/{}, same order {}/{}",
                c.pairs,
                c.actuators,
                c.check_top,
                c.argmax_agree,
                c.steps,
                100.0 * c.argmax_agree as f64 / c.steps.max(1) as f64,
                c.same_sets,
                c.pairs,
                c.identical_sets,
                c.pairs
            );
            crate::report_line!(to_stderr,
                "  mean MG f32 {:.5}, quantised {:.5} ({:+.2} %), largest per-pair difference {:.2} %",
                c.mean_mg_f32,
                c.mean_mg_int8,
                100.0 * (c.mean_mg_int8 - c.mean_mg_f32) / c.mean_mg_f32.max(f64::MIN_POSITIVE),
                100.0 * c.max_rel_mg_diff
            );
            reports.push(c);
        }
        if let Some(j) = &args.json {
            let provenance =
                crate::output::Provenance::of(&args.data, &inst, args.agent.as_deref())?;
            crate::output::write_json(
                j,
                &serde_json::json!({"provenance": provenance, "reports": reports}),
            )?;
        }
    }
    Ok(())
}
