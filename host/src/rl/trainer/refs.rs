//! The references of the validation curve: greedy (eq. 7), the uniform layout and the
//! certified optimum, measured on the run's own validation pairings (the split that selects
//! the checkpoint, so the figure compares like with like). The optimum comes from the main
//! demonstrations file, which holds every pairing it was made for (training skips the
//! validation ones); without it, or when it lacks one of them, there is no exact line.

use sapo_core::lp::LpSolver;
use sapo_core::plan::episode::{run_episode, EpisodeWorkspace};
use sapo_core::plan::policy::{uniform_layout, Greedy};

use crate::problem::{Metrics, Pair, Surrogate};
use crate::rl::checkpoint::ValReference;
use crate::rl::demofile::{DemoFile, GapSource};
use crate::rl::env::StopRule;
use crate::rl::RlError;

/// Mean MG and RMSG of `forces` on `pairs` (one force vector per pair).
fn means(surrogate: &Surrogate, pairs: &[Pair], sets: &[Vec<f64>]) -> (f64, f64) {
    let mut mg = 0.0;
    let mut rmsg = 0.0;
    for (p, f) in pairs.iter().zip(sets) {
        let m = Metrics::of(&surrogate.apply(&p.psi, f));
        mg += m.mg;
        rmsg += m.rmsg;
    }
    let k = pairs.len().max(1) as f64;
    (mg / k, rmsg / k)
}

/// The LP's forces for `set` on `psi` (every actuator's, zero when unused).
fn forces_of(
    surrogate: &Surrogate,
    lp: &mut LpSolver<f64>,
    psi: &[f64],
    set: &[u8],
) -> Result<Vec<f64>, RlError> {
    let plant = surrogate.plant()?;
    lp.solve(&plant, psi, set)?;
    let mut f = vec![0.0; surrogate.m];
    lp.forces_full(&mut f);
    Ok(f)
}

/// Greedy's, uniform's (count mode) and the exact optimum's (with `file`) means on `val`.
pub(super) fn validation_references(
    surrogate: &Surrogate,
    val: &[Pair],
    stop: StopRule,
    file: Option<&DemoFile>,
) -> Result<Vec<ValReference>, RlError> {
    let plant = surrogate.plant()?;
    let mut ws = Box::new(EpisodeWorkspace::<f64>::new());
    let mut greedy = Vec::with_capacity(val.len());
    for p in val {
        let out = run_episode(&plant, &p.psi, stop.to_core(), &mut Greedy, 0, &mut ws)?;
        greedy.push(out.forces[..surrogate.m].to_vec());
    }
    let reference = |label: &str, forces: &[Vec<f64>]| {
        let (mg, rmsg) = means(surrogate, val, forces);
        ValReference {
            label: label.into(),
            mg,
            rmsg,
            pairings: val.len(),
        }
    };
    let mut out = vec![reference("greedy", &greedy)];
    if stop.spec.is_some() {
        return Ok(out);
    }
    let mut lp = Box::new(LpSolver::<f64>::new());
    let layout = uniform_layout(surrogate.m, stop.max);
    let mut uniform = Vec::with_capacity(val.len());
    for p in val {
        uniform.push(forces_of(surrogate, &mut lp, &p.psi, &layout)?);
    }
    out.push(reference("uniform", &uniform));
    if let Some(file) = file.filter(|f| f.actuators == stop.max && f.mg_spec.is_none()) {
        let sets: std::collections::HashMap<&str, &[u8]> = file
            .entries
            .iter()
            .filter_map(|e| match &e.gap {
                GapSource::Pairing(name) => Some((name.as_str(), e.set.as_slice())),
                GapSource::Generated(_) => None,
            })
            .collect();
        if val.iter().all(|p| sets.contains_key(p.name.as_str())) {
            let mut exact = Vec::with_capacity(val.len());
            for p in val {
                exact.push(forces_of(
                    surrogate,
                    &mut lp,
                    &p.psi,
                    sets[p.name.as_str()],
                )?);
            }
            out.push(reference("exact", &exact));
        }
    }
    Ok(out)
}
