//! The pairs of a run: the training pairings split into training and validation (by the seed),
//! and the certified optima its demonstrations files give for the training part (with
//! [`DemoKinds::All`] their generated gaps, which join the training pairs).

use std::collections::HashMap;

use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

use crate::problem::{Instance, Pair, Split};
use crate::rl::demofile::{DemoFile, GapSource};
use crate::rl::{DemoKinds, RlError, TrainConfig};

/// Splits the training pairings into (training, validation), deterministically by `rng`.
pub fn split_pairings(
    mut pairings: Vec<Pair>,
    val: usize,
    rng: &mut ChaCha8Rng,
) -> Result<(Vec<Pair>, Vec<Pair>), RlError> {
    if pairings.len() < 2 {
        return Err(RlError::Config(format!(
            "need at least 2 training pairings, the instance has {}",
            pairings.len()
        )));
    }
    pairings.shuffle(rng);
    // Keep at least half of the pairings for training on small instances.
    let val = val.min(pairings.len() / 2);
    let train = pairings.split_off(val);
    Ok((train, pairings))
}

/// Optima of the demonstrations files, as `(pair index in the training pairs, set)`.
#[derive(Debug, Default)]
pub(super) struct FileOptima {
    /// From the main file (`--demos-file`).
    pub sets: Vec<(usize, Vec<u8>)>,
    /// From the prefix files (`--prefix-demos-file`).
    pub prefix: Vec<(usize, Vec<u8>)>,
    /// Pairings of the main file that are validation pairings of this run (skipped).
    pub skipped_val: usize,
}

/// The split and the optima.
pub(super) struct RunPairs {
    /// Training pairs: the training part of the pairings, then the generated gaps.
    pub train: Vec<Pair>,
    /// Validation pairings (checkpoint selection only).
    pub val: Vec<Pair>,
    /// Optima of the files (empty without `--demos-file`).
    pub optima: FileOptima,
}

impl RunPairs {
    /// Splits the pairings (the seed's first draw) and reads the files' optima.
    pub fn new(inst: &Instance, cfg: &TrainConfig, rng: &mut ChaCha8Rng) -> Result<Self, RlError> {
        let (mut train, val) =
            split_pairings(inst.training_pairings(), cfg.hyper.val_pairings, rng)?;
        let mut optima = FileOptima::default();
        // Prefix files come only with a demonstrations file (`config::check`).
        if let Some(file) = &cfg.demos_file {
            let index: HashMap<String, usize> = train
                .iter()
                .enumerate()
                .map(|(i, p)| (p.name.clone(), i))
                .collect();
            let mut generated = Vec::new();
            file.check_against(inst, cfg.actuators, cfg.mg_spec)?;
            optima.skipped_val = file_optima(
                file,
                &index,
                train.len(),
                cfg.demo_kinds,
                &mut generated,
                &mut optima.sets,
            );
            if cfg.demos > 0 && cfg.demos < optima.sets.len() {
                optima.sets.shuffle(rng);
                optima.sets.truncate(cfg.demos);
                optima.sets.sort_by_key(|(i, _)| *i);
            }
            if optima.sets.is_empty() {
                return Err(RlError::Config(
                    "the demonstrations file has no optimum of a training pairing of this run"
                        .into(),
                ));
            }
            for (k, file) in cfg.prefix_demos.iter().enumerate() {
                // Prefix targets (`config::check`: a count-mode run with a demonstrations
                // file): optima of fewer actuators, or the smallest sets meeting a spec, of the
                // same data.
                file.check_prefix_against(inst, cfg.actuators)
                    .map_err(|e| RlError::Config(format!("--prefix-demos-file #{}: {e}", k + 1)))?;
                let before = optima.prefix.len();
                file_optima(
                    file,
                    &index,
                    train.len(),
                    cfg.demo_kinds,
                    &mut generated,
                    &mut optima.prefix,
                );
                if optima.prefix.len() == before {
                    return Err(RlError::Config(format!(
                        "--prefix-demos-file #{}: no optimum of a training pairing of this run",
                        k + 1
                    )));
                }
            }
            train.extend(generated);
        }
        Ok(RunPairs { train, val, optima })
    }
}

/// The optima of `file` this run uses, appended to `sets` as `(pair, set)`: its pairings in the
/// training part (`index`; validation pairings are skipped and counted, the return value) and,
/// with [`DemoKinds::All`], its generated gaps, which are appended to `generated` (their pair
/// index follows the `train_len` training pairs and the gaps generated before).
fn file_optima(
    file: &DemoFile,
    index: &HashMap<String, usize>,
    train_len: usize,
    kinds: DemoKinds,
    generated: &mut Vec<Pair>,
    sets: &mut Vec<(usize, Vec<u8>)>,
) -> usize {
    let mut skipped_val = 0usize;
    for e in &file.entries {
        match &e.gap {
            GapSource::Pairing(name) => match index.get(name) {
                Some(&i) => sets.push((i, e.set.clone())),
                None => skipped_val += 1,
            },
            GapSource::Generated(psi) => {
                if kinds == DemoKinds::All {
                    sets.push((train_len + generated.len(), e.set.clone()));
                    generated.push(Pair {
                        name: format!("generated#{}", generated.len()),
                        split: Split::Train,
                        psi: psi.clone(),
                    });
                }
            }
        }
    }
    skipped_val
}
