//! Command-line argument groups shared by the binaries (`sapo`'s subcommands and `sim`): one
//! clap definition each, flattened where they are used, so that an option means the same and
//! is checked the same wherever it appears.
//!
//! - [`DataArgs`]: where the pairs come from (`--data`, `--pairs`, `--surrogate`,
//!   `--model-seed`), for every command that reads a problem;
//! - [`SplitArg`] and [`StopArgs`]: which pairs, and the stop rule (`-M`, `--mg-spec`);
//! - [`SearchArgs`] (with [`SwapArg`]): the planner's search setting, `--search`, `--beam`,
//!   `--check-top`, `--swap`, `--swap-top`, `--lp-budget`, `--deadline-ms`, as `sapo eval`,
//!   `sapo controller plan` and `sim` take them. Its defaults and ranges are the core's
//!   ([`PlannerConfig`]), never repeated here.

use crate::eval::config_label;
use sapo_core::plan::planner::{ConfigError, PlannerConfig, Swap};

/// Where the pairs come from, shared by every subcommand that reads a problem.
#[derive(clap::Args, Debug, Clone)]
pub struct DataArgs {
    /// Data set directory (the Lutz et al. layout: fea/, shapes/, pairs.csv). Without it the
    /// built-in fuselage model is used.
    #[arg(long, value_name = "DIR")]
    pub data: Option<std::path::PathBuf>,
    /// A pairs CSV in the `pairs.csv` format, at any path. Its shape cells are absolute
    /// paths, paths relative to the data set's `shapes/`, or paths relative to the pairs file's
    /// own folder (tried in that order).
    #[arg(long, value_name = "FILE", requires = "data")]
    pub pairs: Option<std::path::PathBuf>,
    /// A surrogate file (what `sapo surrogate fit --out FILE` writes) used instead of fitting
    /// U from the data set's fea/ runs.
    #[arg(long, value_name = "FILE", requires = "data")]
    pub surrogate: Option<std::path::PathBuf>,
    /// Seed of the built-in model's shape generator (refused with --data).
    #[arg(long, default_value_t = 2024, conflicts_with = "data")]
    pub model_seed: u64,
}

impl DataArgs {
    /// Loads the instance: the data set if `--data` is given (only the shapes its pairs use),
    /// else the built-in model.
    pub fn load(&self) -> crate::Result<crate::Instance> {
        self.load_with(false)
    }

    /// [`DataArgs::load`] that also reads the data set's whole training pool (`shapes/train`),
    /// for the subcommands that draw on [`crate::Instance::training_pairings`].
    pub fn load_for_training(&self) -> crate::Result<crate::Instance> {
        self.load_with(true)
    }

    fn load_with(&self, training_pool: bool) -> crate::Result<crate::Instance> {
        match &self.data {
            Some(dir) => Ok(crate::data::load(
                dir,
                &crate::data::LoadOptions {
                    pairs: self.pairs.clone(),
                    surrogate: self.surrogate.clone(),
                    training_pool,
                },
            )?),
            None => {
                let cfg = crate::builtin::BuiltinConfig {
                    seed: self.model_seed,
                    ..Default::default()
                };
                Ok(crate::builtin::instance(&cfg)?)
            }
        }
    }
}

/// Which pairs to use.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum SplitArg {
    /// Training pairs.
    Train,
    /// Test pairs.
    Test,
    /// Both.
    All,
}

impl SplitArg {
    /// As a filter for [`crate::Instance::pairs_of`].
    pub fn filter(self) -> Option<crate::Split> {
        match self {
            SplitArg::Train => Some(crate::Split::Train),
            SplitArg::Test => Some(crate::Split::Test),
            SplitArg::All => None,
        }
    }
}

/// The stop rule options shared by `eval` and `train`.
#[derive(clap::Args, Debug, Clone, Copy)]
#[group(required = true, multiple = false, id = "stop")]
pub struct StopArgs {
    /// Stop at exactly M actuators.
    #[arg(long, short = 'M', value_name = "M")]
    pub actuators: Option<u8>,
    /// Stop as soon as the max gap is <= X (fewest actuators for a tolerance).
    #[arg(long, value_name = "X")]
    pub mg_spec: Option<f64>,
}

impl StopArgs {
    /// The core stop rule; `max` caps spec mode (default: all m actuators).
    pub fn to_stop(
        self,
        max: Option<u8>,
        m: usize,
    ) -> crate::Result<sapo_core::plan::episode::Stop<f64>> {
        use sapo_core::plan::episode::Stop;
        let cap = max.unwrap_or(m as u8);
        if cap == 0 || cap as usize > m {
            return Err(crate::Error::Input(format!(
                "--max-actuators {cap}: the cap must be in 1..={m}"
            )));
        }
        if let (Some(c), Some(cap)) = (self.actuators, max) {
            return Err(crate::Error::Input(format!(
                "--max-actuators {cap} caps --mg-spec; with -M {c} the count is fixed"
            )));
        }
        match (self.actuators, self.mg_spec) {
            (Some(c), _) if c == 0 || c as usize > m => Err(crate::Error::Input(format!(
                "--actuators must be in 1..={m}, got {c}"
            ))),
            (Some(c), _) => Ok(Stop::Count(c)),
            (None, Some(x)) if !(x.is_finite() && x >= 0.0) => Err(crate::Error::Input(format!(
                "--mg-spec must be a finite non-negative gap, got {x}"
            ))),
            (None, Some(x)) => Ok(Stop::Spec { mg: x, max: cap }),
            (None, None) => Err(crate::Error::Input("give --actuators or --mg-spec".into())),
        }
    }
}

/// The 1-swap local search of the planner ([`Swap`]).
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum SwapArg {
    /// No local search.
    Off,
    /// Take the first improving swap (candidates in the policy's order), repeat.
    First,
    /// Take the best improving swap of every pass, repeat until none improves.
    Best,
}

impl From<SwapArg> for Swap {
    fn from(s: SwapArg) -> Swap {
        match s {
            SwapArg::Off => Swap::Off,
            SwapArg::First => Swap::First,
            SwapArg::Best => Swap::Best,
        }
    }
}

/// The help of `--search`, from the core's defaults (so that it cannot repeat a stale one).
fn search_help() -> clap::builder::StyledStr {
    format!(
        "The default search: {} for a policy that ranks its candidates (sapo-rl, sapo-rees, the \
         controller's network), {} for greedy (PlannerConfig::SEARCH, SEARCH_LP_ONLY); the \
         options below override its parts",
        config_label(&PlannerConfig::SEARCH),
        config_label(&PlannerConfig::SEARCH_LP_ONLY)
    )
    .into()
}

/// The planner's search options (`sapo_core::plan::planner`), for the sequential policies
/// (greedy, sapo-rl, sapo-rees, the controller's). Without them a policy runs its plain episode
/// ([`PlannerConfig::plain`]).
#[derive(clap::Args, Debug, Clone, Copy, Default)]
pub struct SearchArgs {
    /// The default search ([`PlannerConfig::search`]); the options below override its parts.
    #[arg(long, help = search_help())]
    pub search: bool,
    /// Beam width W (1..=16): the W best sets by MG survive each step.
    #[arg(long, value_name = "W")]
    pub beam: Option<u8>,
    /// LP-check the K best candidates by the policy's score at every node (policies that rank
    /// their candidates; default 1 = the plain policy). Greedy LP-checks every candidate by
    /// definition.
    #[arg(long, value_name = "K", value_parser = clap::value_parser!(u8).range(1..))]
    pub check_top: Option<u8>,
    /// 1-swap local search of the best set after the construction (`--swap` alone: best).
    #[arg(long, value_enum, value_name = "MODE", num_args = 0..=1, default_missing_value = "best")]
    pub swap: Option<SwapArg>,
    /// Swap candidates LP-tried per actuator taken out, the policy's best first (policies that
    /// rank their candidates; default all).
    #[arg(long, value_name = "K", value_parser = clap::value_parser!(u8).range(1..))]
    pub swap_top: Option<u8>,
    /// Most LP solves per plan; the plain episode always completes, so 0 = no solve beyond it
    /// (default: the search's budget, none without --search).
    #[arg(long, value_name = "N")]
    pub lp_budget: Option<u32>,
    /// Time allowed per plan in milliseconds (the search returns its best complete set then).
    #[arg(long, value_name = "MS")]
    pub deadline_ms: Option<f64>,
}

impl SearchArgs {
    /// Whether any search option is given.
    pub fn is_set(&self) -> bool {
        self.search
            || self.beam.is_some()
            || self.check_top.is_some()
            || self.swap.is_some()
            || self.swap_top.is_some()
            || self.lp_budget.is_some()
            || self.deadline_ms.is_some()
    }

    /// The planner setting for a policy whose scores rank its candidates (`ranks`) or not
    /// (greedy), checked by the core ([`PlannerConfig::check_for`]); a refusal names the
    /// option.
    pub fn config(&self, ranks: bool) -> Result<PlannerConfig, crate::Error> {
        let base = if self.search {
            PlannerConfig::search(ranks)
        } else {
            PlannerConfig::plain(ranks)
        };
        // NaN and negative milliseconds become 0 us, infinity u64::MAX: both refused below.
        let deadline_us = self.deadline_ms.map(|ms| (ms * 1e3) as u64);
        let cfg = PlannerConfig {
            beam: self.beam.unwrap_or(base.beam),
            check_top: self.check_top.unwrap_or(base.check_top),
            swap: self.swap.map_or(base.swap, Swap::from),
            swap_top: self.swap_top.unwrap_or(base.swap_top),
            lp_budget: self.lp_budget.or(base.lp_budget),
            deadline_us: deadline_us.or(base.deadline_us),
            exclude: 0,
        };
        cfg.check_for(ranks).map_err(|e| self.refusal(e, &cfg))?;
        Ok(cfg)
    }

    /// The core's refusal in the command line's words.
    fn refusal(&self, e: ConfigError, cfg: &PlannerConfig) -> crate::Error {
        let msg = match e {
            ConfigError::CheckTop(k) => format!(
                "--check-top {k}: K must be at most {} (values of m or more check every candidate)",
                sapo_core::K_MAX
            ),
            ConfigError::Beam(w) => format!(
                "--beam {w}: the beam width must be 1..={}",
                sapo_core::plan::planner::BEAM_MAX
            ),
            ConfigError::SwapTop(k) => format!(
                "--swap-top {k}: K must be at most {} (values of m or more try every candidate)",
                sapo_core::M_MAX
            ),
            ConfigError::SwapTopWithoutSwap => "--swap-top needs --swap".into(),
            ConfigError::Deadline => format!(
                "--deadline-ms {}: must be a positive number of milliseconds (at least 0.001, at most one hour)",
                self.deadline_ms.unwrap_or(0.0)
            ),
            ConfigError::CheckTopNeedsRanking => {
                "--check-top does not apply to greedy, which LP-checks every candidate".into()
            }
            ConfigError::SwapTopNeedsRanking => {
                "--swap-top does not apply to greedy, which LP-checks every candidate".into()
            }
            // Not settable from the command line.
            e => format!("{e} ({cfg:?})"),
        };
        crate::Error::Input(msg)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(clap::Parser, Debug)]
    struct Cli {
        #[command(flatten)]
        search: SearchArgs,
    }

    fn parse(args: &[&str]) -> SearchArgs {
        Cli::try_parse_from(std::iter::once("x").chain(args.iter().copied()))
            .unwrap()
            .search
    }

    #[test]
    fn the_defaults_are_the_cores() {
        assert_eq!(parse(&[]).config(true).unwrap(), PlannerConfig::plain(true));
        assert_eq!(parse(&[]).config(false).unwrap(), PlannerConfig::PLAIN);
        assert_eq!(
            parse(&["--search"]).config(true).unwrap(),
            PlannerConfig::SEARCH
        );
        assert_eq!(
            parse(&["--search"]).config(false).unwrap(),
            PlannerConfig::SEARCH_LP_ONLY
        );
        let c = parse(&[
            "--search",
            "--beam",
            "8",
            "--lp-budget",
            "0",
            "--deadline-ms",
            "1.5",
        ])
        .config(true)
        .unwrap();
        assert_eq!(
            c,
            PlannerConfig {
                beam: 8,
                lp_budget: Some(0),
                deadline_us: Some(1500),
                ..PlannerConfig::SEARCH
            }
        );
    }

    #[test]
    fn what_does_not_apply_is_refused_by_option() {
        let refused = |args: &[&str], ranks: bool| {
            let e = parse(args).config(ranks).unwrap_err();
            assert!(e.is_input());
            e.to_string()
        };
        assert!(refused(&["--check-top", "3"], false).starts_with("--check-top does not apply"));
        assert!(refused(&["--swap", "--swap-top", "3"], false).starts_with("--swap-top does not"));
        assert!(refused(&["--swap-top", "3"], true).contains("--swap-top needs --swap"));
        assert!(refused(&["--beam", "17"], true).starts_with("--beam 17"));
        assert!(refused(&["--beam", "0"], false).starts_with("--beam 0"));
        assert!(refused(&["--check-top", "20"], true).starts_with("--check-top 20"));
        for ms in ["0", "-1", "NaN", "inf", "4e6", "0.0001"] {
            let arg = format!("--deadline-ms={ms}");
            assert!(
                refused(&[arg.as_str()], true).starts_with("--deadline-ms"),
                "{ms}"
            );
        }
        for zero in ["--check-top", "--swap-top"] {
            assert!(Cli::try_parse_from(["x", zero, "0"]).is_err(), "{zero} 0");
        }
    }

    #[test]
    fn the_help_names_the_cores_default() {
        let help = search_help().to_string();
        assert!(
            help.contains(&config_label(&PlannerConfig::SEARCH)),
            "{help}"
        );
    }
}
