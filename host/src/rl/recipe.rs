//! The default training recipe: what `sapo train --data D -M K` does without tuning flags, for
//! any plant.
//!
//! - **Certified optima as demonstrations**, built once and cached (`--cache DIR`, else the
//!   folder of `--out`) under a name that carries the data's fingerprint and every setting
//!   that changes the optima ([`DemoSpec::file_name`]): the optimal `M`-sets of every training
//!   pairing and of [`Recipe::generated`] generated training gaps; as prefix targets of a
//!   count-mode run, the optimal sets of [`Recipe::prefix_counts`] fewer actuators and the
//!   smallest sets meeting the spec, each for the pairings and [`Recipe::prefix_generated`]
//!   generated gaps (the first ones of the main file: the generator does not depend on M).
//! - **The widest network the controller affords** ([`widest_hidden`]): the largest hidden
//!   width whose int8 copy stays within [`MACS_BUDGET`] multiply-accumulates per decision step
//!   and [`INT8_BUDGET_BYTES`] of int8 weights for this plant's `n` and `m`.
//! - **Spec-aware selection** (`select_spec`): the checkpoint with the fewest spec-mode
//!   actuators on validation within 2 % of the best validation MG.
//!
//! The files are the ones `sapo demos` writes ([`build`] is its solver), so a cached file can
//! also be made, inspected or reused by hand.

use std::path::{Path, PathBuf};
use std::time::Instant;

use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::demofile::{self, DemoEntry, DemoFile, DemoFileError, GapSource, GenConfig, ParError};
use super::env::StopRule;
use super::net::{Arch, Features, NetKind, INT8_BUDGET_BYTES, MACS_BUDGET};
use crate::problem::Instance;

/// Training episodes.
pub const EPISODES: usize = 1500;
/// State features.
pub const FEATURES: Features = Features::DeltaDuals;
/// Generated training gaps in the main file.
pub const GENERATED: usize = 6000;
/// Generated gaps in each prefix file.
pub const PREFIX_GENERATED: usize = 3000;
/// Final learning rate as a fraction of the first.
pub const LR_END_FACTOR: f64 = 1.0;
/// Final learning rate of pre-training as a fraction of the first.
pub const PRETRAIN_LR_END_FACTOR: f64 = 1.0;
/// Training pairings held out for the checkpoint selection.
pub const VAL_PAIRINGS: usize = 200;
/// Pre-training passes over the demonstrations.
pub const PRETRAIN_EPOCHS: f64 = 5.0;
/// Weight averaging from this fraction of the episodes (`none`: no average).
pub const AVERAGE_FROM: &str = "0.2";
/// Orders each optimal set is walked in.
pub const DEMO_ORDERS: usize = 3;
/// The loss on demonstrations.
pub const RANK_LOSS: super::RankLoss = super::RankLoss::Margin;
/// Share of demonstrations in each minibatch during the episodes (`none`: uniform).
pub const DEMO_RATIO: &str = "none";

/// Evaluations during pre-training.
pub const PRETRAIN_EVALS: usize = 8;
/// DAgger rounds after pre-training.
pub const DAGGER_ROUNDS: usize = 0;
/// Passes over the demonstrations after each DAgger round.
pub const DAGGER_EPOCHS: f64 = 1.0;

/// One demonstrations file: which optima of which gaps.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DemoSpec {
    /// Actuators M (the cap with a spec).
    pub actuators: usize,
    /// Spec mode: the smallest optimal sets meeting this max gap.
    pub mg_spec: Option<f64>,
    /// Training pairings solved (drawn by the seed; all of them when at least their number).
    pub pairings: usize,
    /// Generated training gaps solved in addition.
    pub generated: usize,
    /// Shapes mixed on each side of a generated gap.
    pub gen_mix: usize,
    /// Dirichlet concentration of the generator.
    pub gen_alpha: f64,
    /// Seed of the pairing draw and of the generator.
    pub seed: u64,
}

impl DemoSpec {
    /// The cache file's name: the data's fingerprint and every setting of the optima, e.g.
    /// `demos-fadfdf1309ecd325-M5-p1640-g6000-mix3-a1-s1.demos` (`-spec0.03` in spec mode).
    pub fn file_name(&self, fingerprint: u64, pairings_available: usize) -> String {
        let spec = self.mg_spec.map_or(String::new(), |s| format!("-spec{s}"));
        let gen = if self.generated == 0 {
            String::new()
        } else {
            format!("-mix{}-a{}", self.gen_mix, self.gen_alpha)
        };
        format!(
            "demos-{fingerprint:016x}-M{}{spec}-p{}-g{}{gen}-s{}.demos",
            self.actuators,
            self.pairings.min(pairings_available),
            self.generated,
            self.seed
        )
    }

    fn stop(&self) -> StopRule {
        StopRule {
            max: self.actuators,
            spec: self.mg_spec,
        }
    }
}

/// What [`build`] did.
#[derive(Clone, Debug, PartialEq)]
pub struct BuildStats {
    /// Real pairings solved.
    pub pairings: usize,
    /// Generated gaps solved.
    pub generated: usize,
    /// Wall-clock seconds of the exact solves.
    pub wall_s: f64,
    /// Threads used.
    pub threads: usize,
    /// LP solves in all.
    pub lp_solves: u64,
    /// Initial MG of every entry, in the file's order (the generator's validation).
    pub initial_mg: Vec<f64>,
}

/// Why building a demonstrations file failed.
#[derive(Debug, thiserror::Error)]
pub enum BuildError {
    /// A setting or the data was refused (an input error).
    #[error("{0}")]
    Input(#[from] crate::Error),
    /// An exact solve failed.
    #[error("exact solver: {0}")]
    Exact(#[from] crate::exact::ExactError),
    /// A worker panicked.
    #[error("an exact-solve worker panicked")]
    Panicked,
    /// The file could not be written or was refused.
    #[error("{0}")]
    File(#[from] DemoFileError),
}

/// Solves the optima of `spec` on `threads` threads (`tick` gets the number done so far):
/// what `sapo demos` and the recipe write. The result does not depend on the thread count.
pub fn build(
    inst: &Instance,
    spec: &DemoSpec,
    incumbent: crate::exact::Incumbent,
    threads: usize,
    tick: &(dyn Fn(usize, usize) + Sync),
) -> Result<(DemoFile, BuildStats), BuildError> {
    let m = inst.surrogate.m;
    if spec.actuators == 0 || spec.actuators > m.min(sapo_core::M_MAX) {
        return Err(crate::Error::Input(format!(
            "--actuators must be in 1..={}, got {}",
            m.min(sapo_core::M_MAX),
            spec.actuators
        ))
        .into());
    }
    if let Some(s) = spec.mg_spec {
        if !(s.is_finite() && s > 0.0) {
            return Err(
                crate::Error::Input(format!("--mg-spec must be a positive gap, got {s}")).into(),
            );
        }
    }
    let mut rng = ChaCha8Rng::seed_from_u64(spec.seed);
    let mut pairings = inst.training_pairings();
    let initial: Vec<f64> = pairings.iter().map(|p| max_abs(&p.psi)).collect();
    pairings.shuffle(&mut rng);
    pairings.truncate(spec.pairings);
    let generated = demofile::generate_gaps(
        inst,
        &initial,
        spec.generated,
        GenConfig {
            mix: spec.gen_mix,
            alpha: spec.gen_alpha,
        },
        &mut rng,
    )?;
    let mut gaps: Vec<(GapSource, &[f64])> = pairings
        .iter()
        .map(|p| (GapSource::Pairing(p.name.clone()), p.psi.as_slice()))
        .collect();
    gaps.extend(
        generated
            .iter()
            .map(|g| (GapSource::Generated(Vec::new()), g.as_slice())),
    );
    if gaps.is_empty() {
        return Err(crate::Error::Input(
            "nothing to solve (--pairings 0 and --generated 0)".into(),
        )
        .into());
    }
    let total = gaps.len();
    let plant = inst
        .surrogate
        .plant()
        .map_err(|e| crate::Error::Input(format!("plant: {e}")))?;
    let stop = spec.stop();
    let t0 = Instant::now();
    let solve = |i: usize| super::demos::optimal_solution(&plant, gaps[i].1, stop, incumbent);
    let sols = demofile::par_map(total, threads, &solve, &|done| tick(done, total)).map_err(
        |e| match e {
            ParError::Failed(e) => BuildError::Exact(e),
            ParError::Panicked => BuildError::Panicked,
        },
    )?;
    let wall_s = t0.elapsed().as_secs_f64();
    let lp_solves = sols.iter().map(|s| s.lp_solves).sum();
    let mut entries = Vec::with_capacity(total);
    let mut initial_mg = Vec::with_capacity(total);
    for ((src, psi), sol) in gaps.into_iter().zip(sols) {
        initial_mg.push(max_abs(psi));
        let gap = match src {
            GapSource::Generated(_) => GapSource::Generated(psi.to_vec()),
            p => p,
        };
        entries.push(DemoEntry {
            gap,
            set: sol.set,
            mg: sol.mg,
        });
    }
    let file = DemoFile {
        actuators: spec.actuators,
        mg_spec: spec.mg_spec,
        fingerprint: demofile::fingerprint(inst),
        n: inst.surrogate.n,
        entries,
    };
    Ok((
        file,
        BuildStats {
            pairings: pairings.len(),
            generated: generated.len(),
            wall_s,
            threads: threads.clamp(1, total),
            lp_solves,
            initial_mg,
        },
    ))
}

fn max_abs(v: &[f64]) -> f64 {
    v.iter().fold(0.0f64, |a, x| a.max(x.abs()))
}

/// A demonstrations file of the run: where it is and whether this run built it.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DemoFileRecord {
    /// The role: `main` or `prefix`.
    pub role: String,
    /// The file (as given, or in the cache).
    pub path: String,
    /// Its settings (`None` for a file given by `--demos-file` / `--prefix-demos-file`).
    pub spec: Option<DemoSpec>,
    /// Entries in the file.
    pub entries: usize,
    /// Whether this run solved it (false: reused from the cache or given).
    pub built: bool,
}

/// The file of `spec` in `cache`: read when it is there (and refused, naming it, when it does
/// not match the data or the settings), else solved and written. Returns the file, its path
/// and the seconds spent building (0 when reused).
pub fn ensure(
    inst: &Instance,
    spec: &DemoSpec,
    cache: &Path,
    threads: usize,
    tick: &(dyn Fn(usize, usize) + Sync),
) -> Result<(DemoFile, PathBuf, Option<BuildStats>), BuildError> {
    let fp = demofile::fingerprint(inst);
    let available = inst.training_pairings().len();
    let path = cache.join(spec.file_name(fp, available));
    if path.is_file() {
        let file = DemoFile::load(&path)?;
        let fits = file.actuators == spec.actuators
            && file.mg_spec == spec.mg_spec
            && file.fingerprint == fp;
        if !fits {
            return Err(crate::Error::Input(format!(
                "the cached demonstrations file {} is not what its name says (M = {}, spec {:?}, fingerprint {:016x}); delete it to rebuild",
                path.display(),
                file.actuators,
                file.mg_spec,
                file.fingerprint
            ))
            .into());
        }
        return Ok((file, path, None));
    }
    let (file, stats) = build(
        inst,
        spec,
        crate::exact::Incumbent::default(),
        threads,
        tick,
    )?;
    // Written under a temporary name first: an interrupted run leaves no half file in the cache.
    let tmp = path.with_extension(format!("demos.tmp{}", std::process::id()));
    file.save(&tmp)?;
    std::fs::rename(&tmp, &path).map_err(|source| DemoFileError::Io {
        path: path.display().to_string(),
        source,
    })?;
    Ok((file, path, Some(stats)))
}

/// The widest hidden layer (at most the core's `H_MAX`) whose network fits the controller's
/// budgets for a plant of `n` gap components and `m` candidates: [`MACS_BUDGET`]
/// multiply-accumulates per decision step and [`INT8_BUDGET_BYTES`] of int8 weights
/// ([`Arch::check`]). `None` when not even width 1 fits.
pub fn widest_hidden(kind: NetKind, n: usize, m: usize, features: Features) -> Option<usize> {
    (1..=sapo_core::net::qnet::H_MAX).rev().find(|&hidden| {
        let a = Arch {
            kind,
            n,
            m,
            features,
            hidden,
        };
        a.macs_per_step() <= MACS_BUDGET && a.int8_weight_bytes() <= INT8_BUDGET_BYTES
    })
}

/// The recipe's settings for one run (every one overridable on the command line).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Recipe {
    /// Generated training gaps in the main file.
    pub generated: usize,
    /// Counts of the count-mode prefix files (fewer than M).
    pub prefix_counts: Vec<usize>,
    /// Generated gaps in every prefix file.
    pub prefix_generated: usize,
    /// The spec of the spec-mode prefix file and of the spec-aware selection.
    pub spec: Option<f64>,
}

impl Recipe {
    /// The default for a count-mode run of `actuators` on a plant of `m` candidates with the
    /// assembly's gap spec `spec`.
    pub fn default_for(actuators: usize, spec: Option<f64>) -> Recipe {
        Recipe {
            generated: 6000,
            prefix_counts: (1..=2)
                .filter_map(|d| actuators.checked_sub(d))
                .filter(|&k| k >= 1)
                .collect(),
            prefix_generated: 3000,
            spec,
        }
    }

    /// The files of a count-mode run of `actuators` from every training pairing: the main file
    /// and the prefix files.
    pub fn files(&self, actuators: usize, seed: u64, gen: GenConfig) -> (DemoSpec, Vec<DemoSpec>) {
        let base = DemoSpec {
            actuators,
            mg_spec: None,
            pairings: usize::MAX,
            generated: self.generated,
            gen_mix: gen.mix,
            gen_alpha: gen.alpha,
            seed,
        };
        let mut prefix: Vec<DemoSpec> = self
            .prefix_counts
            .iter()
            .map(|&k| DemoSpec {
                actuators: k,
                generated: self.prefix_generated,
                ..base
            })
            .collect();
        if let Some(s) = self.spec {
            prefix.push(DemoSpec {
                mg_spec: Some(s),
                generated: self.prefix_generated,
                ..base
            });
        }
        (base, prefix)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_widest_network_is_the_last_width_within_both_budgets() {
        // The real plant (n = 354, m = 18): hidden 95 is the widest with delta_S (1.99 M MACs;
        // 96 is over 2 M), the two-block rows reach the core's 128.
        let w = |f| widest_hidden(NetKind::Dueling, 354, 18, f);
        assert_eq!(w(Features::DeltaDuals), Some(95));
        assert_eq!(w(Features::Delta), Some(95));
        assert_eq!(w(Features::Duals), Some(128));
        assert_eq!(w(Features::Paper), Some(128));
        for f in [Features::DeltaDuals, Features::Duals] {
            let h = w(f).unwrap_or(0);
            let at = |hidden| Arch {
                kind: NetKind::Dueling,
                n: 354,
                m: 18,
                features: f,
                hidden,
            };
            assert!(at(h).check().is_ok());
            if h < sapo_core::net::qnet::H_MAX {
                assert!(at(h + 1).check().is_err());
            }
        }
        // A larger plant: the int8 bytes bind before the MACs.
        let big = widest_hidden(NetKind::Dueling, 2000, 4, Features::Paper).unwrap_or(0);
        let a = Arch {
            kind: NetKind::Dueling,
            n: 2000,
            m: 4,
            features: Features::Paper,
            hidden: big + 1,
        };
        assert!(a.int8_weight_bytes() > INT8_BUDGET_BYTES, "{big}");
    }

    #[test]
    fn cache_names_carry_the_fingerprint_and_every_setting() {
        let s = DemoSpec {
            actuators: 5,
            mg_spec: None,
            pairings: usize::MAX,
            generated: 6000,
            gen_mix: 3,
            gen_alpha: 1.0,
            seed: 1,
        };
        assert_eq!(
            s.file_name(0xfadf_df13_09ec_d325, 1640),
            "demos-fadfdf1309ecd325-M5-p1640-g6000-mix3-a1-s1.demos"
        );
        let spec = DemoSpec {
            mg_spec: Some(0.03),
            generated: 0,
            pairings: 40,
            ..s
        };
        assert_eq!(
            spec.file_name(1, 1640),
            "demos-0000000000000001-M5-spec0.03-p40-g0-s1.demos"
        );
        let r = Recipe::default_for(5, Some(0.03));
        let (main, prefix) = r.files(5, 1, GenConfig::default());
        assert_eq!((main.actuators, main.generated), (5, GENERATED));
        let names: Vec<(usize, Option<f64>)> =
            prefix.iter().map(|p| (p.actuators, p.mg_spec)).collect();
        assert_eq!(names, vec![(4, None), (3, None), (5, Some(0.03))]);
        assert_eq!(
            Recipe::default_for(1, None).prefix_counts,
            Vec::<usize>::new()
        );
    }
}
