//! `sapo`: the workstation CLI (evaluate placement policies, fit the surrogate, train and
//! export agents, plot, benchmark). Run `sapo --help`.

use clap::{Parser, Subcommand};
use sapo::cli;
use std::process::ExitCode;

/// Actuator placement and force planning for composite fuselage shape control.
#[derive(Parser, Debug)]
#[command(name = "sapo", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Evaluate a placement policy on the data set's pairs (or the built-in model's).
    Eval(cli::eval::Args),
    /// Fit or inspect the linear surrogate U.
    #[command(subcommand)]
    Surrogate(cli::surrogate::Command),
    /// Certified optimal sets of training gaps, computed on every core, as a reusable file.
    Demos(cli::demos::Args),
    /// Ranking quality of trained agents: top-1/3/6 recall of the optimal set's next member.
    Rank(cli::rank::Args),
    /// Train an agent (SAPO-RL, SAPO-ReEs or PPO).
    Train(cli::train::Args),
    /// Export a trained agent as an int8 weight blob for the controller.
    Export(cli::export::Args),
    /// Draw figures (learning curves, cross-sections, actuator counts).
    #[command(subcommand)]
    Plot(cli::plot::Command),
    /// Benchmarks (the core LP against clarabel).
    #[command(subcommand)]
    Bench(cli::bench::Command),
    /// Train SAPO-RL and PPO for the same wall-clock budget and compare them.
    Compare(cli::compare::Args),
    /// The main job: train a small agent on the built-in model, evaluate, plot, summarise.
    Demo(cli::demo::Args),
    /// Talk to an actuator controller over its serial link (a port, a socket, or QEMU).
    Controller(cli::controller::Args),
}

fn main() -> ExitCode {
    sapo::output::default_sigpipe();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Eval(a) => cli::eval::run(a),
        Command::Surrogate(c) => cli::surrogate::run(c),
        Command::Demos(a) => cli::demos::run(a),
        Command::Rank(a) => cli::rank::run(a),
        Command::Train(a) => cli::train::run(a),
        Command::Export(a) => cli::export::run(a),
        Command::Plot(c) => cli::plot::run(c),
        Command::Bench(c) => cli::bench::run(c),
        Command::Compare(a) => cli::compare::run(a),
        Command::Demo(a) => cli::demo::run(a),
        Command::Controller(a) => cli::controller::run(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(sapo::error::exit_code(&e))
        }
    }
}
