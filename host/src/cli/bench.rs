//! (under construction)

/// Subcommands.
#[derive(clap::Subcommand, Debug)]
pub enum Command {
    /// Placeholder.
    Todo,
}

/// Runs the subcommand.
pub fn run(_c: Command) -> anyhow::Result<()> {
    anyhow::bail!("not built yet")
}
