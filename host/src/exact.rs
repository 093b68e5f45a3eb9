//! The certified optimum of problem (3): the best set of `M` actuators, by branch and bound.
//!
//! `f(S)` (the force LP's optimal max gap) only decreases as `S` grows. A node fixes some
//! actuators in (`I`) and some out (`X`); every completion `S` with `I ⊆ S ⊆ I ∪ R` (`R` the
//! undecided ones) has `f(S) >= f(I ∪ R)`, so the LP over all not-yet-excluded actuators bounds
//! the node. The search is depth-first:
//!
//! - the branching actuator is the undecided one with the largest scaled force in the node's
//!   LP solution (the one the relaxation needs most: excluding it raises the bound most);
//! - the *exclude* child is explored first; its LP is warm-started from the parent's forces
//!   with that actuator's force removed (a feasible point), so it costs a few pivots;
//! - the *include* child has the same LP as its parent: no solve;
//! - a node whose bound is not below the incumbent (less a relative `1e-9`) is pruned; a node
//!   with `|I ∪ R| = M` is a leaf.
//!
//! The incumbent starts from the best heuristic set that is cheap to get, which makes the
//! pruning sharp from the first node: by default the core planner's ([`sapo_core::plan::planner`])
//! LP-only beam (greedy ranking, W = 4) followed by best-improvement 1-swaps
//! ([`Incumbent::Planner`]); [`Incumbent::GreedySwap`] is the earlier greedy (eq. 7) with
//! first-improvement 1-swaps. Either way the result is the same optimum; only the work differs. Every LP is the core's exact active-set solver (f64), whose
//! solutions are certificate-checked in the tests; the result is therefore the optimum up to the
//! relative tolerance `1e-9`.
//!
//! Spec mode (section 4.4): the smallest `M` for which `min_{|S| = M} f(S) <= spec`, found by
//! increasing `M` with the spec as the incumbent bound (every node above the spec is pruned).

use sapo_core::lp::{LpError, LpSolver};
use sapo_core::plan::episode::{run_episode, EpisodeWorkspace, Stop};
use sapo_core::plan::policy::Greedy;
use sapo_core::plant::Plant;
use sapo_core::M_MAX;

/// The heuristic set the branch and bound starts from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum Incumbent {
    /// The planner: LP-only beam of width 4 (`INCUMBENT_BEAM`), then best-improvement 1-swaps.
    #[default]
    Planner,
    /// Greedy (eq. 7), then first-improvement 1-swaps (at most 4 passes).
    GreedySwap,
}

/// Beam width of the planner's incumbent.
pub const INCUMBENT_BEAM: u8 = 4;

/// Why the exact search failed.
#[derive(Debug, thiserror::Error)]
pub enum ExactError {
    /// An LP failed.
    #[error("exact: {0}")]
    Lp(#[from] LpError),
    /// Greedy (the initial incumbent) failed.
    #[error("exact: initial incumbent: {0}")]
    Episode(#[from] sapo_core::plan::episode::EpisodeError),
    /// The planner (the initial incumbent) failed.
    #[error("exact: initial incumbent: {0}")]
    Planner(#[from] sapo_core::plan::planner::PlannerError),
    /// `M` is zero or larger than the number of actuators.
    #[error("exact: cannot choose {0} of {1} actuators")]
    BadCount(usize, usize),
}

/// The optimum for one pair.
#[derive(Clone, Debug, PartialEq)]
pub struct ExactSolution {
    /// The optimal set, sorted.
    pub set: Vec<u8>,
    /// Forces in lbf, in the order of `set`.
    pub forces: Vec<f64>,
    /// `f(set)`.
    pub mg: f64,
    /// Branch-and-bound nodes visited.
    pub nodes: u64,
    /// LPs solved.
    pub lp_solves: u64,
    /// Whether the spec was met (count mode: `true`).
    pub met: bool,
}

struct Search<'a> {
    plant: &'a Plant<'a, f64>,
    psi: &'a [f64],
    m: usize,
    count: usize,
    best_mg: f64,
    best_set: u32,
    /// Prune nodes whose bound is `>= limit`; stop at the first leaf below it if `first`.
    nodes: u64,
    lp_solves: u64,
}

const REL: f64 = 1e-9;

fn mask_to_set(mask: u32, m: usize) -> Vec<u8> {
    (0..m as u8).filter(|&e| mask & (1 << e) != 0).collect()
}

impl Search<'_> {
    fn explore(&mut self, inc: u32, avail: u32, lp: &LpSolver<f64>) -> Result<(), ExactError> {
        self.nodes += 1;
        let bound = lp.mg();
        if bound >= self.best_mg * (1.0 - REL) {
            return Ok(());
        }
        if avail.count_ones() as usize == self.count {
            self.best_mg = bound;
            self.best_set = avail;
            return Ok(());
        }
        if inc.count_ones() as usize == self.count {
            // Only I itself completes this node.
            let set = mask_to_set(inc, self.m);
            let mut leaf = LpSolver::new();
            let start = forces_for(lp, &set);
            leaf.solve_from(self.plant, self.psi, &set, &start)?;
            self.lp_solves += 1;
            if leaf.mg() < self.best_mg * (1.0 - REL) {
                self.best_mg = leaf.mg();
                self.best_set = inc;
            }
            return Ok(());
        }
        // Branch on the undecided actuator with the largest scaled force.
        let set = lp.set();
        let mut pick = usize::MAX;
        let mut pick_v = f64::INFINITY;
        for (j, &e) in set.iter().enumerate() {
            if inc & (1 << e) != 0 {
                continue;
            }
            let (c, h) = lp.scaling(j);
            let v = ((lp.force(j) - c) / h).abs();
            // Largest scaled force first: its exclusion raises the bound most, so the exclude
            // child is pruned early and the include child fills I quickly (7x fewer LPs on the
            // real data than smallest-force-first).
            let v = -v;
            if v < pick_v {
                pick_v = v;
                pick = j;
            }
        }
        let Some(&e) = set.get(pick) else {
            return Ok(());
        };
        // Exclude e (first).
        let child_set: Vec<u8> = set.iter().copied().filter(|&a| a != e).collect();
        let start = forces_for(lp, &child_set);
        let mut child = LpSolver::new();
        child.solve_from(self.plant, self.psi, &child_set, &start)?;
        self.lp_solves += 1;
        self.explore(inc, avail & !(1 << e), &child)?;
        // Include e: same relaxation.
        self.explore(inc | (1 << e), avail, lp)
    }
}

/// The forces of `lp` for the members of `set` (lbf), in `set`'s order.
fn forces_for(lp: &LpSolver<f64>, set: &[u8]) -> Vec<f64> {
    let mut full = [0.0; M_MAX];
    lp.forces_full(&mut full);
    set.iter().map(|&e| full[e as usize]).collect()
}

/// The planner's best set (LP-only beam, best-improvement 1-swaps): the initial incumbent.
fn planner_incumbent(
    plant: &Plant<f64>,
    psi: &[f64],
    count: usize,
) -> Result<(u32, f64, u64), ExactError> {
    use sapo_core::plan::planner::{plan, PlannerConfig, PlannerWorkspace, Swap};
    let mut ws = Box::new(PlannerWorkspace::<f64>::new());
    let cfg = PlannerConfig {
        beam: INCUMBENT_BEAM,
        swap: Swap::Best,
        ..PlannerConfig::PLAIN
    };
    let out = plan(
        plant,
        psi,
        Stop::Count(count as u8),
        &cfg,
        &mut Greedy,
        &mut sapo_core::clock::NoClock,
        &mut ws,
    )?;
    let mask = out.set.iter().fold(0u32, |a, &e| a | (1 << e));
    Ok((mask, out.mg, out.lp_solves as u64))
}

/// Greedy followed by first-improvement 1-swap local search: the initial incumbent.
fn incumbent(plant: &Plant<f64>, psi: &[f64], count: usize) -> Result<(u32, f64, u64), ExactError> {
    let mut ws = EpisodeWorkspace::<f64>::new();
    let out = run_episode(
        plant,
        psi,
        Stop::Count(count as u8),
        &mut Greedy,
        0,
        &mut ws,
    )?;
    let mut solves = ws.lp_solves() as u64;
    let mut mask: u32 = out.set.iter().fold(0, |a, &e| a | (1 << e));
    let mut mg = out.mg;
    let m = plant.m();
    let mut cur = LpSolver::new();
    cur.solve(plant, psi, &mask_to_set(mask, m))?;
    solves += 1;
    let mut lp = LpSolver::new();
    let mut improved = true;
    let mut passes = 0;
    while improved && passes < 4 {
        improved = false;
        passes += 1;
        'outer: for out_e in 0..m {
            if mask & (1 << out_e) == 0 {
                continue;
            }
            for in_e in 0..m {
                if mask & (1 << in_e) != 0 {
                    continue;
                }
                let cand = (mask & !(1 << out_e)) | (1 << in_e);
                let set = mask_to_set(cand, m);
                // Warm: the incumbent's forces for the kept members, zero for the new one.
                let start = forces_for(&cur, &set);
                lp.solve_from(plant, psi, &set, &start)?;
                solves += 1;
                if lp.mg() < mg * (1.0 - 1e-12) {
                    mg = lp.mg();
                    mask = cand;
                    std::mem::swap(&mut cur, &mut lp);
                    improved = true;
                    continue 'outer;
                }
            }
        }
    }
    Ok((mask, mg, solves))
}

fn finish(
    plant: &Plant<f64>,
    psi: &[f64],
    mask: u32,
    nodes: u64,
    solves: u64,
    met: bool,
) -> Result<ExactSolution, ExactError> {
    let set = mask_to_set(mask, plant.m());
    let mut lp = LpSolver::new();
    lp.solve(plant, psi, &set)?;
    let mut forces = vec![0.0; set.len()];
    lp.forces_in_order(&mut forces);
    Ok(ExactSolution {
        set,
        forces,
        mg: lp.mg(),
        nodes,
        lp_solves: solves + 1,
        met,
    })
}

/// The optimal set of exactly `count` actuators for one pair (planner incumbent).
pub fn exact_count(
    plant: &Plant<f64>,
    psi: &[f64],
    count: usize,
) -> Result<ExactSolution, ExactError> {
    exact_count_with(plant, psi, count, Incumbent::default())
}

/// [`exact_count`] from the given kind of incumbent (same optimum, different work).
pub fn exact_count_with(
    plant: &Plant<f64>,
    psi: &[f64],
    count: usize,
    start: Incumbent,
) -> Result<ExactSolution, ExactError> {
    let m = plant.m();
    if count == 0 || count > m {
        return Err(ExactError::BadCount(count, m));
    }
    let all: Vec<u8> = (0..m as u8).collect();
    let all_mask: u32 = (1u32 << m) - 1;
    if count == m {
        return finish(plant, psi, all_mask, 1, 0, true);
    }
    let (mask, mg, solves) = match start {
        Incumbent::Planner => planner_incumbent(plant, psi, count)?,
        Incumbent::GreedySwap => incumbent(plant, psi, count)?,
    };
    let mut root = LpSolver::new();
    root.solve(plant, psi, &all)?;
    let mut s = Search {
        plant,
        psi,
        m,
        count,
        best_mg: mg,
        best_set: mask,
        nodes: 0,
        lp_solves: solves + 1,
    };
    s.explore(0, all_mask, &root)?;
    let (best, nodes, lps) = (s.best_set, s.nodes, s.lp_solves);
    finish(plant, psi, best, nodes, lps, true)
}

/// The smallest number of actuators (at most `max`) whose optimal set meets `mg <= spec`, and
/// that set. If even `max` actuators cannot meet it, the optimum at `max` with `met = false`.
pub fn exact_spec(
    plant: &Plant<f64>,
    psi: &[f64],
    spec: f64,
    max: usize,
) -> Result<ExactSolution, ExactError> {
    let m = plant.m();
    if max > m {
        return Err(ExactError::BadCount(max, m));
    }
    let psi_mg = psi.iter().fold(0.0f64, |a, v| a.max(v.abs()));
    if psi_mg <= spec || max == 0 {
        return Ok(ExactSolution {
            set: vec![],
            forces: vec![],
            mg: psi_mg,
            nodes: 0,
            lp_solves: 0,
            met: psi_mg <= spec,
        });
    }
    let all: Vec<u8> = (0..m as u8).collect();
    let all_mask: u32 = (1u32 << m) - 1;
    let mut root = LpSolver::new();
    root.solve(plant, psi, &all)?;
    let mut nodes = 0;
    let mut solves = 1;
    if root.mg() > spec {
        // Infeasible at any count: report the optimum at the cap.
        let mut sol = exact_count(plant, psi, max)?;
        sol.met = false;
        return Ok(sol);
    }
    for count in 1..=max {
        if count == m {
            return finish(plant, psi, all_mask, nodes, solves, true);
        }
        // The spec is the incumbent bound: a leaf below it proves the count sufficient; the
        // search then continues to the optimum at this count (cheap once it is known feasible).
        let mut s = Search {
            plant,
            psi,
            m,
            count,
            best_mg: spec * (1.0 + 2.0 * REL),
            best_set: 0,
            nodes: 0,
            lp_solves: 0,
        };
        s.explore(0, all_mask, &root)?;
        nodes += s.nodes;
        solves += s.lp_solves;
        if s.best_set != 0 {
            return finish(plant, psi, s.best_set, nodes, solves, true);
        }
    }
    let mut sol = exact_count(plant, psi, max)?;
    sol.met = false;
    Ok(sol)
}
