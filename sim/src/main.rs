//! `sim`: the controller (the firmware's code) against the desktop plant, per-pair table.
//!
//! ```text
//! cargo run -p sim --release -- --seeded 1 --noise 0.0005 --dead 17 --corrupt-every 3
//! ```

use clap::Parser;
use sapo::agent::{export_blob, FloatNet, Rounding, CALIBRATION_STATES};
use sapo::args::SearchArgs;
use sapo_core::net::qnet::Features;
use sapo_core::wire::msg::StopRule;
use sim::{run, Fault, SimConfig};
use std::path::PathBuf;
use std::process::ExitCode;

/// Run the actuator controller against the simulated plant.
#[derive(Parser, Debug)]
#[command(name = "sim", version, about)]
struct Args {
    /// Data set directory (default: the built-in fuselage model).
    #[arg(long, value_name = "DIR")]
    data: Option<PathBuf>,
    /// Agent checkpoint to export and run (int8), compared with its f32 policy.
    #[arg(long, value_name = "FILE", conflicts_with = "seeded")]
    agent: Option<PathBuf>,
    /// A seeded random network of the controller's architecture instead.
    #[arg(long, value_name = "SEED")]
    seeded: Option<u64>,
    /// Actuators per episode.
    #[arg(long, short = 'M', default_value_t = 10)]
    actuators: u8,
    /// The planner's setting of every request: the options of `sapo eval` (the default search
    /// for the controller's network, or greedy's without one).
    #[command(flatten)]
    search: SearchArgs,
    /// Measurement noise (standard deviation per gap component).
    #[arg(long, default_value_t = 0.0)]
    noise: f64,
    /// This actuator delivers no force.
    #[arg(long, value_name = "J", conflicts_with = "stuck")]
    dead: Option<usize>,
    /// This actuator is stuck at FORCE lbf (`J:FORCE`).
    #[arg(long, value_name = "J:FORCE")]
    stuck: Option<String>,
    /// Corrupt every K-th request frame on the link.
    #[arg(long, value_name = "K", default_value_t = 0)]
    corrupt_every: usize,
    /// Seed of the noise and the link.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Write the table as JSON with its provenance (`-`: standard output, the table then
    /// goes to standard error).
    #[arg(long, value_name = "FILE")]
    json: Option<PathBuf>,
    /// Run an agent on a plant other than the one it was trained on (its sidecar's plant
    /// fingerprint differs from the data given): a warning instead of an error.
    #[arg(long, requires = "agent")]
    allow_other_plant: bool,
    /// Close the loop: after the forces are applied the measured gap goes back to the
    /// controller, which flags actuators that did not act and re-plans without them.
    #[arg(long)]
    closed_loop: bool,
    /// Print the fault matrix instead (every test pair clean, with --noise only, with one
    /// dead and with one stuck actuator, all in closed loop; --noise defaults to 0.0005 here).
    #[arg(long, conflicts_with_all = ["dead", "stuck", "closed_loop"])]
    fault_matrix: bool,
    /// With --fault-matrix: the certified optimum without the faulty actuator as reference
    /// (branch and bound per pair: slow).
    #[arg(long, requires = "fault_matrix")]
    exact: bool,
}

fn main_inner(args: Args) -> anyhow::Result<()> {
    // With `--json -` the JSON is the result on standard output and the table goes to stderr.
    let to_stderr = args.json.as_deref().is_some_and(sapo::output::is_stdout);
    let inst = match &args.data {
        Some(d) => sapo::data::load_dataset(d, None)?,
        None => sapo::builtin::instance(&sapo::builtin::BuiltinConfig::default())?,
    };
    let s = &inst.surrogate;
    check_options(&args, s.m)?;
    let net = match (&args.agent, args.seeded) {
        (Some(p), _) => {
            sapo::binding::check_agent_plant(p, s, args.allow_other_plant)?;
            Some(FloatNet::load(p)?)
        }
        (None, Some(seed)) => Some(FloatNet::seeded(s.n, s.m, Features::Paper, (64, 64), seed)),
        (None, None) => None,
    };
    let blob = match &net {
        Some(n) => Some(
            export_blob(
                n,
                s,
                &inst.training_pairings(),
                CALIBRATION_STATES,
                Rounding::default(),
            )?
            .blob,
        ),
        None => None,
    };
    let fault = match (args.dead, &args.stuck) {
        (Some(j), _) => Some(Fault::Dead(j)),
        (None, Some(spec)) => {
            let (j, f) = spec
                .split_once(':')
                .ok_or_else(|| sapo::Error::Input("--stuck wants J:FORCE".into()))?;
            let bad = || sapo::Error::Input(format!("--stuck {spec}: wants J:FORCE"));
            let j: usize = j.trim().parse().map_err(|_| bad())?;
            let f: f32 = f.trim().parse().map_err(|_| bad())?;
            check_actuator("--stuck", j, s.m)?;
            if !f.is_finite() || f64::from(f.abs()) > sapo::data::FORCE_LIMIT {
                return Err(sapo::Error::Input(format!(
                    "--stuck {spec}: the force must be finite, at most {:e} lbf in magnitude",
                    sapo::data::FORCE_LIMIT
                ))
                .into());
            }
            Some(Fault::Stuck(j, f))
        }
        (None, None) => None,
    };
    // The planner's setting: the default search or the plain policy, then the options, for
    // the controller's network (its scores rank) or greedy.
    let search = args.search.config(net.is_some())?;
    let cfg = SimConfig {
        noise_std: args.noise,
        fault,
        corrupt_every: args.corrupt_every,
        stop: StopRule::Count(args.actuators),
        search,
        seed: args.seed,
        closed_loop: args.closed_loop,
    };
    let pairs = inst.pairs_of(Some(sapo::Split::Test));
    if args.fault_matrix {
        let noise = if args.noise > 0.0 { args.noise } else { 5e-4 };
        let (rows, _) = sim::fault_matrix(s, blob.as_deref(), &pairs, &cfg, noise, args.exact)?;
        sapo::report_line!(
            to_stderr,
            "{:<6} {:>5} {:>9} {:>12} {:>10} {:>12} {:>10}",
            "case",
            "runs",
            "detected",
            "false alarm",
            "MG open",
            "MG re-plan",
            "MG exact"
        );
        for r in &rows {
            sapo::report_line!(
                to_stderr,
                "{:<6} {:>5} {:>9} {:>12} {:>10.5} {:>12.5} {:>10}",
                r.case,
                r.runs,
                r.detected,
                r.false_alarms,
                r.mean_mg_open,
                r.mean_mg_closed,
                r.mean_mg_exact.map_or("-".into(), |v| format!("{v:.5}"))
            );
        }
        sapo::report_line!(to_stderr, "(noise: {noise} per gap component; stuck: the largest-force actuator at F - 400 sign F)");
        if let Some(j) = &args.json {
            write_json(j, &args, &inst, "faults", &rows)?;
        }
        return Ok(());
    }
    let rows = run(s, blob.as_deref(), net.as_ref(), &pairs, &cfg)?;
    sapo::report_line!(
        to_stderr,
        "{:<12} {:>8} {:>3} {:>9} {:>10} {:>10} {:>10}  {:<5} actuators",
        "pair",
        "status",
        "try",
        "MG0",
        "predicted",
        "achieved",
        "f32 agent",
        "same"
    );
    for r in &rows {
        sapo::report_line!(
            to_stderr,
            "{:<12} {:>8} {:>3} {:>9.5} {:>10.5} {:>10.5} {:>10}  {:<5} {:?}",
            r.name,
            r.status,
            r.attempts,
            r.mg0,
            r.mg_predicted,
            r.mg_achieved,
            r.mg_f32.map_or("-".into(), |v| format!("{v:.5}")),
            r.same_as_f32.map_or("-".into(), |b| b.to_string()),
            r.actuators
        );
    }
    let n = rows.len().max(1) as f64;
    sapo::report_line!(
        to_stderr,
        "mean: MG0 {:.5}, predicted {:.5}, achieved {:.5}{}",
        rows.iter().map(|r| r.mg0).sum::<f64>() / n,
        rows.iter().map(|r| r.mg_predicted).sum::<f64>() / n,
        rows.iter().map(|r| r.mg_achieved).sum::<f64>() / n,
        if rows.iter().all(|r| r.mg_f32.is_some()) {
            format!(
                ", f32 agent {:.5}",
                rows.iter().filter_map(|r| r.mg_f32).sum::<f64>() / n
            )
        } else {
            String::new()
        }
    );
    if let Some(j) = &args.json {
        write_json(j, &args, &inst, "pairs", &rows)?;
    }
    Ok(())
}

/// Writes `rows` under `key` beside the run's provenance (the data, its plant fingerprint, the
/// agent and its CRC-64, the seed, as every `sapo` JSON carries); `-` is standard output.
fn write_json(
    path: &std::path::Path,
    args: &Args,
    inst: &sapo::Instance,
    key: &str,
    rows: &impl serde::Serialize,
) -> anyhow::Result<()> {
    let data = sapo::args::DataArgs {
        data: args.data.clone(),
        pairs: None,
        surrogate: None,
        model_seed: sapo::builtin::BuiltinConfig::default().seed,
    };
    let provenance =
        sapo::output::Provenance::of(&data, inst, args.agent.as_deref())?.with_seed(args.seed);
    let mut value = serde_json::json!({ "provenance": provenance });
    value[key] = serde_json::to_value(rows)?;
    Ok(sapo::output::write_json(path, &value)?)
}

/// Refuses options outside the instance (`m` actuators) or without meaning: every option is
/// honoured or refused, none is silently ignored.
fn check_options(args: &Args, m: usize) -> anyhow::Result<()> {
    let bad = |msg: String| -> anyhow::Result<()> { Err(sapo::Error::Input(msg).into()) };
    if args.actuators == 0 || args.actuators as usize > m {
        return bad(format!(
            "-M {}: the actuator count must be in 1..={m}",
            args.actuators
        ));
    }
    if let Some(j) = args.dead {
        check_actuator("--dead", j, m)?;
    }
    let limit = sapo::data::LENGTH_LIMIT;
    if !(args.noise.is_finite() && args.noise >= 0.0 && args.noise <= limit) {
        return bad(format!(
            "--noise {}: the standard deviation must be in 0..={limit:e} inches",
            args.noise
        ));
    }
    Ok(())
}

/// An actuator index of the instance.
fn check_actuator(option: &str, j: usize, m: usize) -> anyhow::Result<()> {
    if j >= m {
        return Err(sapo::Error::Input(format!(
            "{option} {j}: actuators are numbered 0..={}",
            m - 1
        ))
        .into());
    }
    Ok(())
}

fn main() -> ExitCode {
    sapo::output::default_sigpipe();
    match main_inner(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(sapo::error::exit_code(&e))
        }
    }
}
