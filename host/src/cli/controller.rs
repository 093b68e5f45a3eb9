//! `sapo controller`: talk to an actuator controller over its serial link.
//!
//! ```text
//! sapo controller --port /dev/ttyUSB0 info
//! sapo controller --qemu info
//! sapo controller --qemu plan --data ../shared/data/lutz2024 --split test -M 10 --json out.json
//! sapo controller --socket /tmp/uart.sock plan --source A.npy --target B.npy -M 10
//! ```
//!
//! The link is the controller's: one frame per message (`sapo_core::wire::frame`: COBS of the
//! postcard message and its CRC-32, `0x00`-delimited), a [`Request`] from the host and a
//! [`Reply`] back, strictly one request in flight (the UARTs hold one byte). Transports:
//!
//! - `--port DEV` (`--baud`, default 115200): a real serial port (`serialport` crate), e.g. an
//!   STM32F407 on USART2 behind a USB-serial adapter;
//! - `--socket PATH`: a unix socket that QEMU (`-serial unix:PATH,server=on`) serves;
//! - `--qemu` (`--image ELF`, default the image built with `--profile firmware` in
//!   `target/`): boots the image in `qemu-system-arm -machine mps2-an386` with UART0 on a
//!   unix socket in a temporary directory (`-serial unix:...`; nothing listens on the
//!   network) and the image in its `uart` mode; the image's console goes to `--qemu-log` or
//!   is discarded; QEMU is stopped when the command ends.
//!
//! `info` prints what the controller runs. `plan` first asks for `info` and refuses a
//! controller whose plant is not the one of the data given (n, m or the plant fingerprint
//! differ) unless `--allow-other-plant`; then every gap goes to the controller as a plan
//! request with the search options of `sapo eval` (`--search`, `--beam`, ...: one definition,
//! [`crate::args::SearchArgs`]) and its reply's actuators and forces are evaluated on the
//! host's surrogate exactly as `sapo eval` does (same table, same JSON). The gaps: the pairs of `--data` (`--pairs`,
//! `--split`), or one pair of shape files (`--source`, `--target`, `.npy` as in the data set),
//! or one gap vector (`--gap`, a `.npy` of n float64 values).

use crate::args::SearchArgs;
use crate::args::{DataArgs, SplitArg, StopArgs};
use crate::eval::{evaluate, planner_label, Plan, Planner};
use crate::link::{Client, LinkError, Transport};
use crate::problem::{Pair, Surrogate};
use sapo_core::plan::episode::Stop;
use sapo_core::wire::msg::{
    InfoReply, PlanEndpoint, PlanRequest, PolicyInfo, Search, Status, StopRule,
};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Where the controller is.
#[derive(clap::Args, Debug, Clone)]
#[group(required = true, multiple = false, id = "transport")]
pub struct LinkArgs {
    /// A serial port (e.g. /dev/ttyUSB0).
    #[arg(long, value_name = "DEV")]
    pub port: Option<String>,
    /// A unix socket served by QEMU's `-serial unix:PATH,server=on`.
    #[arg(long, value_name = "PATH")]
    pub socket: Option<PathBuf>,
    /// Boot the controller image in QEMU (mps2-an386) and talk to its emulated UART.
    #[arg(long)]
    pub qemu: bool,
}

/// Talk to an actuator controller over its serial link.
#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(flatten)]
    link: LinkArgs,
    /// Baud rate of `--port`.
    #[arg(long, default_value_t = 115_200, requires = "port")]
    baud: u32,
    /// The image `--qemu` boots (default: target/thumbv7em-none-eabihf/firmware/mps2_an386).
    #[arg(long, value_name = "ELF", requires = "qemu")]
    image: Option<PathBuf>,
    /// Write the QEMU image's console here (default: discarded).
    #[arg(long, value_name = "FILE", requires = "qemu")]
    qemu_log: Option<PathBuf>,
    /// Seconds to wait for each reply.
    #[arg(long, default_value_t = 60.0)]
    timeout: f64,
    #[command(subcommand)]
    command: Command,
}

/// What to ask.
#[derive(clap::Subcommand, Debug)]
pub enum Command {
    /// Firmware version, plant n and m, force bounds, policy, model fingerprints.
    Info,
    /// Plan (and apply) forces for gaps; prints and writes what `sapo eval` does.
    Plan(Box<PlanArgs>),
}

/// `plan`'s options.
#[derive(clap::Args, Debug)]
pub struct PlanArgs {
    #[command(flatten)]
    data: DataArgs,
    /// Which pairs of the data (without --source/--target/--gap).
    #[arg(long, value_enum, default_value_t = SplitArg::Test)]
    split: SplitArg,
    /// One gap from a shape pair: the source shape (`.npy`, nodes x 2).
    #[arg(long, value_name = "NPY", requires = "target", conflicts_with = "gap")]
    source: Option<PathBuf>,
    /// The target shape of the pair.
    #[arg(long, value_name = "NPY", requires = "source")]
    target: Option<PathBuf>,
    /// One gap vector (`.npy` of n float64 values).
    #[arg(long, value_name = "NPY")]
    gap: Option<PathBuf>,
    #[command(flatten)]
    stop: StopArgs,
    /// Cap on the number of actuators in spec mode (default: all).
    #[arg(long, value_name = "M")]
    max_actuators: Option<u8>,
    #[command(flatten)]
    search: SearchArgs,
    /// Plan with a controller whose plant differs from the data's (a warning, not an error).
    #[arg(long)]
    allow_other_plant: bool,
    /// Write the per-pair results and means as JSON (the `sapo eval --json` format).
    #[arg(long, value_name = "FILE")]
    json: Option<PathBuf>,
    /// Print only the means.
    #[arg(long)]
    quiet: bool,
}

/// Prints an info reply.
fn print_info(i: &InfoReply) {
    let (a, b, c) = i.version;
    println!("firmware  {a}.{b}.{c}");
    println!("plant     n = {}, m = {}", i.n, i.m);
    let bounds: Vec<String> =
        i.lo.iter()
            .zip(&i.hi)
            .map(|(l, h)| format!("[{l:.0}, {h:.0}]"))
            .collect();
    println!("bounds    {} lbf", bounds.join(" "));
    match i.policy {
        PolicyInfo::Greedy => println!("policy    greedy (no weights)"),
        PolicyInfo::QNet { features, hidden } => println!(
            "policy    int8 Q-network, features {}, hidden {} x {}",
            sapo_core::net::qnet::Features::from_code(features)
                .map(sapo_core::net::qnet::Features::name)
                .unwrap_or("unknown"),
            hidden.0,
            hidden.1
        ),
    }
    println!("plant fingerprint   {}", crate::binding::hex(i.plant));
    if i.weights != 0 {
        println!("weights fingerprint {}", crate::binding::hex(i.weights));
        println!(
            "weights bound to    {}",
            crate::binding::hex(i.weights_plant)
        );
    }
}

/// The controller as a [`Planner`]: each gap is one plan request.
struct ControllerPlanner {
    client: Client,
    search: Search,
    label: String,
}

impl Planner for ControllerPlanner {
    fn name(&self) -> String {
        self.label.clone()
    }

    fn plan(&mut self, s: &Surrogate, psi: &[f64], stop: Stop<f64>) -> crate::Result<Plan> {
        let rule = match stop {
            Stop::Count(c) => StopRule::Count(c),
            Stop::Spec { mg, max } => StopRule::Spec { mg: mg as f32, max },
        };
        let g: Vec<f32> = psi.iter().map(|&v| v as f32).collect();
        let id = self.client.id();
        let req = PlanRequest::new(id, rule, 0, &g)
            .ok_or_else(|| {
                crate::Error::Input(format!("a gap of {} values is longer than N_MAX", g.len()))
            })?
            .with_search(self.search);
        let reply = self.client.send::<PlanEndpoint>(&req)?;
        if reply.status != Status::Ok {
            return Err(LinkError::Refused {
                id,
                status: reply.status,
                detail: reply.detail,
            }
            .into());
        }
        if !(reply.chosen.len() == reply.forces.len()
            && reply.chosen.iter().all(|&e| (e as usize) < s.m))
        {
            return Err(LinkError::MalformedReply.into());
        }
        Ok(Plan {
            actuators: reply.chosen.to_vec(),
            forces: reply.forces.iter().map(|&f| f as f64).collect(),
            lp_solves: Some(reply.lp_solves),
            cut: reply.cut.into(),
        })
    }
}

/// Reads a gap vector (`.npy`, n finite float64 values in any 1 x n or n x 1 layout, each at
/// most [`crate::data::LENGTH_LIMIT`] inches in magnitude, as a shape's coordinates).
fn read_gap(path: &Path, n: usize) -> anyhow::Result<Vec<f64>> {
    let bad = |e: crate::data::DataError| {
        anyhow::Error::from(crate::Error::Input(format!("gap {}: {e}", path.display())))
    };
    let gap = crate::data::npy::read_f64_matrix(path, n, 1)
        .or_else(|_| crate::data::npy::read_f64_matrix(path, 1, n))
        .map_err(bad)?;
    crate::data::within(path, &gap, "length", crate::data::LENGTH_LIMIT).map_err(bad)?;
    Ok(gap)
}

/// Runs `sapo controller`.
pub fn run(args: Args) -> anyhow::Result<()> {
    // Bad plan options are refused before a controller is touched (or QEMU booted): as for
    // a controller with a network here, for greedy's too once `info` says which it runs.
    if let Command::Plan(p) = &args.command {
        p.search.config(true)?;
    }
    if !(args.timeout.is_finite() && args.timeout > 0.0) {
        return Err(
            crate::Error::Input("--timeout must be a positive number of seconds".into()).into(),
        );
    }
    let timeout = Duration::from_secs_f64(args.timeout);
    let l = &args.link;
    let mut client = if let Some(port) = &l.port {
        Client::port(port, args.baud, timeout)?
    } else if let Some(sock) = &l.socket {
        Client::socket(sock, timeout)?
    } else {
        let image = args
            .image
            .clone()
            .unwrap_or_else(crate::link::default_image);
        Client::qemu(&image, args.qemu_log.as_deref(), timeout)?
    };
    let info = client.info()?;
    match args.command {
        Command::Info => {
            print_info(&info);
            Ok(())
        }
        Command::Plan(p) => plan(client, &info, *p),
    }
}

fn plan(client: Client, info: &InfoReply, p: PlanArgs) -> anyhow::Result<()> {
    let inst = p.data.load()?;
    let s = &inst.surrogate;
    let stop = p.stop.to_stop(p.max_actuators, s.m)?;
    let here = crate::agent::plant_fingerprint(s)?;
    if info.n as usize != s.n || info.m as usize != s.m {
        return Err(crate::Error::Input(format!(
            "the controller's plant has n = {}, m = {}; the data's n = {}, m = {}",
            info.n, info.m, s.n, s.m
        ))
        .into());
    }
    if info.plant != here {
        let msg = format!(
            "the controller runs plant {}, the data given is plant {}",
            crate::binding::hex(info.plant),
            crate::binding::hex(here)
        );
        if !p.allow_other_plant {
            return Err(
                crate::Error::Input(format!("{msg}; --allow-other-plant to plan anyway")).into(),
            );
        }
        eprintln!("warning: {msg} (--allow-other-plant)");
    }
    let one: Vec<Pair>;
    let pairs: Vec<&Pair> = if let (Some(a), Some(b)) = (&p.source, &p.target) {
        let nodes = s.n / 2;
        let sa = crate::data::load_shape(a, nodes, crate::Split::Test)?;
        let sb = crate::data::load_shape(b, nodes, crate::Split::Test)?;
        one = vec![Pair::from_shapes(&sa, &sb, crate::Split::Test)];
        one.iter().collect()
    } else if let Some(g) = &p.gap {
        one = vec![Pair {
            name: crate::data::shape_name(g),
            split: crate::Split::Test,
            psi: read_gap(g, s.n)?,
        }];
        one.iter().collect()
    } else {
        inst.pairs_of(p.split.filter())
    };
    if pairs.is_empty() {
        return Err(crate::Error::Input("no pairs in the chosen split".into()).into());
    }
    let (policy, ranks) = match info.policy {
        PolicyInfo::Greedy => ("greedy", false),
        PolicyInfo::QNet { .. } => ("int8 Q-network", true),
    };
    let cfg = p.search.config(ranks)?;
    let search = Search::try_from(cfg).map_err(|e| crate::Error::Input(e.to_string()))?;
    let mut planner = ControllerPlanner {
        client,
        search,
        label: planner_label(&format!("controller {policy}"), &cfg),
    };
    let provenance = crate::output::Provenance::of(&p.data, &inst, None)?;
    let report = evaluate(&mut planner, s, &pairs, stop)?;
    Ok(crate::output::emit_report(
        &report,
        p.quiet,
        p.json.as_deref(),
        &provenance,
    )?)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn a_gap_beyond_the_length_limit_is_refused_by_file_and_value() {
        // On 0c08c59 `read_gap` took any finite value: a 1e300 gap went to the controller.
        let dir = std::env::temp_dir().join(format!("sapo-gap-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("gap.npy");
        let mut g = vec![0.01; 6];
        crate::data::npy::write_f64_matrix(&path, 6, 1, &g).unwrap();
        assert_eq!(read_gap(&path, 6).unwrap(), g);
        g[4] = 1e300;
        crate::data::npy::write_f64_matrix(&path, 1, 6, &g).unwrap();
        let e = read_gap(&path, 6).unwrap_err();
        assert_eq!(crate::error::exit_code(&e), 2);
        let msg = format!("{e:#}");
        assert!(msg.contains("gap.npy") && msg.contains("1e300"), "{msg}");
        g[4] = f64::NAN;
        crate::data::npy::write_f64_matrix(&path, 6, 1, &g).unwrap();
        assert_eq!(crate::error::exit_code(&read_gap(&path, 6).unwrap_err()), 2);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
