//! The planner's contract on small synthetic plants: the episode at W = 1 (bit for bit), never
//! worse than the plain policy, the LP-only beam as wide as the set count is exhaustive, the
//! budget and the deadline cut the search but not the incumbent, greedy ignores `check_top`,
//! spec mode finds fewer actuators, and the LP snapshot restores a solver exactly.

#![allow(clippy::unwrap_used)]

use sapo_core::clock::{Clock, NoClock};
use sapo_core::lp::LpSolver;
use sapo_core::plan::episode::{run_episode, EpisodeWorkspace, StepContext, Stop};
use sapo_core::plan::planner::{
    plan, ConfigError, Cut, Phase, PlanOutcome, PlannerConfig, PlannerError, PlannerWorkspace, Swap,
};
use sapo_core::plan::policy::{Greedy, Policy, PolicyError};
use sapo_core::plant::Plant;
use sapo_core::M_MAX;

struct Rng(u64);

impl Rng {
    fn next(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
    fn sym(&mut self) -> f64 {
        2.0 * self.next() - 1.0
    }
}

/// A smooth-ish random plant: each actuator pushes a bump around its own station, so sets
/// matter (as on a fuselage edge), plus a little noise.
struct Instance {
    n: usize,
    m: usize,
    u: Vec<f64>,
    lo: Vec<f64>,
    hi: Vec<f64>,
    psis: Vec<Vec<f64>>,
}

impl Instance {
    fn new(seed: u64, n: usize, m: usize, pairs: usize) -> Self {
        let mut r = Rng(seed);
        let mut u = vec![0.0; n * m];
        for j in 0..m {
            let c = (j as f64 + 0.5) / m as f64;
            let w = 0.08 + 0.1 * r.next();
            for i in 0..n {
                let x = i as f64 / n as f64;
                u[j * n + i] = 1e-3 * ((-(x - c) * (x - c) / (w * w)).exp() + 0.05 * r.sym());
            }
        }
        let psis = (0..pairs)
            .map(|_| {
                let (a, b, p) = (r.sym(), r.sym(), 6.0 * r.next());
                (0..n)
                    .map(|i| {
                        let x = i as f64 / n as f64;
                        0.5 * a * (6.3 * x + p).sin() + 0.3 * b * (12.6 * x).cos() + 0.05 * r.sym()
                    })
                    .collect()
            })
            .collect();
        Instance {
            n,
            m,
            u,
            lo: vec![-1000.0; m],
            hi: vec![1000.0; m],
            psis,
        }
    }
    fn plant(&self) -> Plant<'_, f64> {
        Plant::new(self.n, self.m, &self.u, &self.lo, &self.hi).unwrap()
    }
}

/// A deterministic scoring policy that is a poor guide on purpose (a fixed pseudo-random
/// preference), so the search has something to find.
struct Scrambled(u64);

impl Policy<f64> for Scrambled {
    fn rank(
        &mut self,
        ctx: &StepContext<'_, f64>,
        scores: &mut [f64; M_MAX],
    ) -> Result<(), PolicyError> {
        for (e, s) in scores.iter_mut().enumerate() {
            let h = (self.0 ^ (e as u64 * 0x9E37_79B9) ^ (ctx.chosen as u64) << 7)
                .wrapping_mul(0x2545_F491_4F6C_DD1D);
            *s = (h >> 40) as f64;
        }
        Ok(())
    }
}

fn run(
    inst: &Instance,
    psi: &[f64],
    stop: Stop<f64>,
    cfg: PlannerConfig,
    policy: &mut dyn Policy<f64>,
) -> PlanOutcome<f64> {
    let mut ws = PlannerWorkspace::new();
    plan(
        &inst.plant(),
        psi,
        stop,
        &cfg,
        policy,
        &mut NoClock,
        &mut ws,
    )
    .unwrap()
}

fn cfg(beam: u8, check_top: u8, swap: Swap) -> PlannerConfig {
    PlannerConfig {
        beam,
        check_top,
        swap,
        ..PlannerConfig::PLAIN
    }
}

/// The best MG over every set of `size` (brute force).
fn brute_force(inst: &Instance, psi: &[f64], size: usize) -> f64 {
    let plant = inst.plant();
    let mut lp = LpSolver::new();
    let mut best = f64::INFINITY;
    for mask in 0u32..(1 << inst.m) {
        if mask.count_ones() as usize != size {
            continue;
        }
        let set: Vec<u8> = (0..inst.m as u8)
            .filter(|&e| mask & (1 << e) != 0)
            .collect();
        lp.solve(&plant, psi, &set).unwrap();
        best = best.min(lp.mg());
    }
    best
}

#[test]
fn beam_of_one_is_the_episode_bit_for_bit() {
    let inst = Instance::new(7, 60, 9, 12);
    let plant = inst.plant();
    let mut ews = EpisodeWorkspace::new();
    for psi in &inst.psis {
        for (k, stop) in [
            (0u8, Stop::Count(5)),
            (1, Stop::Count(4)),
            (3, Stop::Count(6)),
        ]
        .into_iter()
        .chain([(2u8, Stop::Spec { mg: 0.2, max: 7 })])
        {
            let mut p = Scrambled(3);
            let e = run_episode(&plant, psi, stop, &mut p, k, &mut ews).unwrap();
            let o = run(&inst, psi, stop, cfg(1, k, Swap::Off), &mut Scrambled(3));
            assert_eq!(o.set, e.set, "check_top {k}");
            assert_eq!(o.mg.to_bits(), e.mg.to_bits());
            assert_eq!(o.forces.map(f64::to_bits), e.forces.map(f64::to_bits));
            assert_eq!(o.lp_solves, e.lp_solves);
            assert_eq!(o.met, e.met);
            assert_eq!(o.cut, None);
            // Greedy too.
            let e = run_episode(&plant, psi, stop, &mut Greedy, 0, &mut ews).unwrap();
            let o = run(&inst, psi, stop, PlannerConfig::PLAIN, &mut Greedy);
            assert_eq!(o.set, e.set);
            assert_eq!(o.mg.to_bits(), e.mg.to_bits());
        }
    }
}

#[test]
fn greedy_ignores_check_top() {
    let inst = Instance::new(11, 50, 8, 6);
    for psi in &inst.psis {
        let base = run(
            &inst,
            psi,
            Stop::Count(4),
            PlannerConfig::PLAIN,
            &mut Greedy,
        );
        for k in [1u8, 2, 3, 8, 18, 19] {
            let o = run(
                &inst,
                psi,
                Stop::Count(4),
                cfg(1, k, Swap::Off),
                &mut Greedy,
            );
            assert_eq!(o.set, base.set, "check_top {k}");
            assert_eq!(o.mg.to_bits(), base.mg.to_bits());
        }
    }
    // Above K_MAX the setting is out of range, for any policy.
    let mut ws = PlannerWorkspace::new();
    let e = plan(
        &inst.plant(),
        &inst.psis[0],
        Stop::Count(4),
        &cfg(1, 20, Swap::Off),
        &mut Greedy,
        &mut NoClock,
        &mut ws,
    );
    assert_eq!(e, Err(PlannerError::Config(ConfigError::CheckTop(20))));
}

#[test]
fn search_is_never_worse_than_the_plain_policy_and_often_better() {
    let inst = Instance::new(5, 70, 10, 16);
    let mut gains = 0;
    for psi in &inst.psis {
        let plain = run(
            &inst,
            psi,
            Stop::Count(4),
            PlannerConfig::PLAIN,
            &mut Scrambled(9),
        );
        for c in [
            cfg(2, 3, Swap::Off),
            cfg(4, 2, Swap::Off),
            cfg(1, 1, Swap::First),
            cfg(1, 1, Swap::Best),
            cfg(4, 3, Swap::Best),
        ] {
            let o = run(&inst, psi, Stop::Count(4), c, &mut Scrambled(9));
            assert!(o.mg <= plain.mg, "{c:?}: {} > plain {}", o.mg, plain.mg);
            assert_eq!(o.plain_mg.map(f64::to_bits), Some(plain.mg.to_bits()));
            assert_eq!(o.set.len(), 4);
            if o.mg < plain.mg * (1.0 - 1e-6) {
                gains += 1;
                assert_ne!(o.found_by, Phase::Plain);
            }
        }
    }
    assert!(
        gains >= 40,
        "search improved on a scrambled policy only {gains} / 80 times"
    );
}

#[test]
fn lp_only_beam_as_wide_as_the_sets_is_exhaustive() {
    // m = 6, M = 2: 15 sets, a beam of 16 keeps them all.
    let inst = Instance::new(13, 40, 6, 8);
    for psi in &inst.psis {
        let o = run(
            &inst,
            psi,
            Stop::Count(2),
            cfg(16, 0, Swap::Off),
            &mut Greedy,
        );
        let bf = brute_force(&inst, psi, 2);
        assert!(
            (o.mg - bf).abs() <= 1e-12 * bf.max(1e-3),
            "{} vs {bf}",
            o.mg
        );
    }
}

#[test]
fn swap_search_reaches_a_local_optimum_close_to_the_exact_one() {
    let inst = Instance::new(17, 60, 9, 10);
    let mut sum = (0.0, 0.0);
    for psi in &inst.psis {
        let o = run(
            &inst,
            psi,
            Stop::Count(3),
            cfg(1, 0, Swap::Best),
            &mut Greedy,
        );
        let bf = brute_force(&inst, psi, 3);
        assert!(o.mg >= bf - 1e-12);
        sum.0 += o.mg;
        sum.1 += bf;
    }
    assert!(
        sum.0 <= 1.05 * sum.1,
        "greedy + swap {} vs exact {}",
        sum.0,
        sum.1
    );
}

#[test]
fn a_top_k_episode_under_a_budget_is_never_worse_than_the_plain_policy() {
    // Issue 25: `--check-top 3 --lp-budget N` returned the top-3 episode's set even where it
    // was worse than the plain (top-1) episode. With a budget the plain episode is the
    // incumbent; the top-K episode replaces it only when better.
    let inst = Instance::new(23, 70, 10, 24);
    let (mut worse_alone, mut better_alone) = (0, 0);
    for psi in &inst.psis {
        let plain = run(
            &inst,
            psi,
            Stop::Count(4),
            PlannerConfig::PLAIN,
            &mut Scrambled(3),
        );
        let top3 = run(
            &inst,
            psi,
            Stop::Count(4),
            cfg(1, 3, Swap::Off),
            &mut Scrambled(3),
        );
        let c = PlannerConfig {
            lp_budget: Some(100_000),
            ..cfg(1, 3, Swap::Off)
        };
        let o = run(&inst, psi, Stop::Count(4), c, &mut Scrambled(3));
        assert!(
            o.mg <= plain.mg,
            "budgeted top-3 {} > plain {}",
            o.mg,
            plain.mg
        );
        assert_eq!(o.mg.to_bits(), top3.mg.min(plain.mg).to_bits());
        assert_eq!(o.plain_mg.map(f64::to_bits), Some(plain.mg.to_bits()));
        if top3.mg > plain.mg {
            worse_alone += 1;
            assert_eq!(o.found_by, Phase::Plain);
            assert_eq!(o.set, plain.set);
        } else if top3.mg < plain.mg {
            better_alone += 1;
            assert_eq!(o.set, top3.set);
        }
    }
    // The case must occur in this instance, or the test could not fail.
    assert!(
        worse_alone >= 2 && better_alone >= 2,
        "{worse_alone} worse, {better_alone} better"
    );
}

#[test]
fn budget_cuts_the_search_not_the_incumbent() {
    let inst = Instance::new(19, 60, 10, 6);
    for psi in &inst.psis {
        let plain = run(
            &inst,
            psi,
            Stop::Count(5),
            PlannerConfig::PLAIN,
            &mut Scrambled(1),
        );
        for budget in [0u32, plain.lp_solves, plain.lp_solves + 7] {
            let c = PlannerConfig {
                lp_budget: Some(budget),
                ..cfg(4, 3, Swap::Best)
            };
            let o = run(&inst, psi, Stop::Count(5), c, &mut Scrambled(1));
            assert_eq!(o.cut, Some(Cut::Budget), "budget {budget}");
            assert_eq!(o.lp_solves, budget.max(plain.lp_solves));
            assert!(o.mg <= plain.mg);
            assert_eq!(o.set.len(), 5);
        }
        let full = run(
            &inst,
            psi,
            Stop::Count(5),
            cfg(4, 3, Swap::Best),
            &mut Scrambled(1),
        );
        assert_eq!(full.cut, None);
        let c = PlannerConfig {
            lp_budget: Some(full.lp_solves),
            ..cfg(4, 3, Swap::Best)
        };
        let o = run(&inst, psi, Stop::Count(5), c, &mut Scrambled(1));
        assert_eq!(
            o.set, full.set,
            "a budget that is not reached changes nothing"
        );
    }
}

/// A clock that advances one tick every time it is read.
struct Ticker(u64);

impl Clock for Ticker {
    fn now(&mut self) -> u64 {
        self.0 += 1;
        self.0
    }
    fn ticks_per_us(&self) -> u64 {
        1
    }
}

#[test]
fn deadline_returns_the_best_complete_set_in_time() {
    let inst = Instance::new(23, 60, 10, 6);
    let plant = inst.plant();
    let mut ws = PlannerWorkspace::new();
    for psi in &inst.psis {
        let plain = run(
            &inst,
            psi,
            Stop::Count(5),
            PlannerConfig::PLAIN,
            &mut Scrambled(2),
        );
        let c = PlannerConfig {
            deadline_us: Some(60),
            ..cfg(4, 3, Swap::Best)
        };
        let mut clock = Ticker(0);
        let o = plan(
            &plant,
            psi,
            Stop::Count(5),
            &c,
            &mut Scrambled(2),
            &mut clock,
            &mut ws,
        )
        .unwrap();
        assert_eq!(o.cut, Some(Cut::Deadline));
        assert!(o.mg <= plain.mg);
        assert!(
            clock.0 <= 60 + 4,
            "ran {} ticks past a 60-tick deadline",
            clock.0
        );
        // A deadline the plain episode cannot meet: an error, nothing to command.
        let c = PlannerConfig {
            deadline_us: Some(3),
            ..cfg(4, 3, Swap::Best)
        };
        let e = plan(
            &plant,
            psi,
            Stop::Count(5),
            &c,
            &mut Scrambled(2),
            &mut Ticker(0),
            &mut ws,
        );
        assert!(matches!(e, Err(PlannerError::Deadline(_))), "{e:?}");
    }
}

#[test]
fn spec_mode_finds_the_fewest_actuators_it_can() {
    let inst = Instance::new(29, 60, 9, 12);
    let mut fewer = 0;
    for psi in &inst.psis {
        let stop = Stop::Spec { mg: 0.25, max: 9 };
        let plain = run(&inst, psi, stop, PlannerConfig::PLAIN, &mut Scrambled(4));
        let o = run(&inst, psi, stop, cfg(2, 2, Swap::Best), &mut Scrambled(4));
        assert!(o.met || !plain.met);
        if o.met {
            assert!(o.mg <= 0.25);
            assert!(o.set.len() <= plain.set.len());
            // No smaller set meets the spec than the exhaustive minimum.
            let min = (0..=9)
                .find(|&c| brute_force(&inst, psi, c) <= 0.25)
                .unwrap();
            assert!(o.set.len() >= min);
            if o.set.len() < plain.set.len() {
                fewer += 1;
            }
        }
    }
    assert!(
        fewer >= 3,
        "spec search used fewer actuators than the plain policy {fewer} times"
    );
}

#[test]
fn bad_settings_are_refused() {
    let inst = Instance::new(31, 20, 4, 1);
    let plant = inst.plant();
    let mut ws = PlannerWorkspace::new();
    for beam in [0u8, 17] {
        let c = cfg(beam, 1, Swap::Off);
        let e = plan(
            &plant,
            &inst.psis[0],
            Stop::Count(2),
            &c,
            &mut Greedy,
            &mut NoClock,
            &mut ws,
        );
        assert_eq!(e, Err(PlannerError::Config(ConfigError::Beam(beam))));
    }
    let e = plan(
        &plant,
        &inst.psis[0],
        Stop::Count(5),
        &PlannerConfig::PLAIN,
        &mut Greedy,
        &mut NoClock,
        &mut ws,
    );
    assert_eq!(e, Err(PlannerError::BadStop));
    let mut bad = inst.psis[0].clone();
    bad[3] = f64::NAN;
    let e = plan(
        &plant,
        &bad,
        Stop::Count(2),
        &PlannerConfig::PLAIN,
        &mut Greedy,
        &mut NoClock,
        &mut ws,
    );
    assert!(matches!(e, Err(PlannerError::Plant(_))), "{e:?}");
}

#[test]
fn every_setting_out_of_range_is_refused_by_the_one_check() {
    use sapo_core::plan::planner::DEADLINE_MAX_US;
    let with = |f: &dyn Fn(&mut PlannerConfig)| {
        let mut c = PlannerConfig::SEARCH;
        f(&mut c);
        c
    };
    for (c, want) in [
        (with(&|c| c.check_top = 20), ConfigError::CheckTop(20)),
        (with(&|c| c.beam = 0), ConfigError::Beam(0)),
        (with(&|c| c.beam = 17), ConfigError::Beam(17)),
        (with(&|c| c.swap_top = 19), ConfigError::SwapTop(19)),
        (
            with(&|c| c.swap = Swap::Off),
            ConfigError::SwapTopWithoutSwap,
        ),
        (with(&|c| c.deadline_us = Some(0)), ConfigError::Deadline),
        (
            with(&|c| c.deadline_us = Some(DEADLINE_MAX_US + 1)),
            ConfigError::Deadline,
        ),
    ] {
        assert_eq!(c.check(), Err(want), "{c:?}");
        assert_eq!(c.check_for(true), Err(want));
    }
    // The defaults pass, each for its kind of policy; what greedy would ignore is refused.
    for c in [PlannerConfig::PLAIN, PlannerConfig::SEARCH_LP_ONLY] {
        assert_eq!(c.check_for(false), Ok(()));
    }
    for c in [PlannerConfig::plain(true), PlannerConfig::SEARCH] {
        assert_eq!(c.check_for(true), Ok(()));
    }
    assert_eq!(
        PlannerConfig::plain(true).check_for(false),
        Err(ConfigError::CheckTopNeedsRanking)
    );
    assert_eq!(
        with(&|c| c.check_top = 0).check_for(false),
        Err(ConfigError::SwapTopNeedsRanking)
    );
    assert_eq!(
        with(&|c| {
            c.lp_budget = Some(0);
            c.deadline_us = Some(DEADLINE_MAX_US);
        })
        .check(),
        Ok(())
    );
}

#[test]
fn a_budget_of_zero_is_the_plain_policy_and_none_is_unlimited() {
    let inst = Instance::new(17, 60, 10, 4);
    for psi in &inst.psis {
        let search = |b| PlannerConfig {
            lp_budget: b,
            ..PlannerConfig::search(true)
        };
        let plain = run(
            &inst,
            psi,
            Stop::Count(4),
            PlannerConfig::plain(true),
            &mut Scrambled(5),
        );
        let zero = run(
            &inst,
            psi,
            Stop::Count(4),
            search(Some(0)),
            &mut Scrambled(5),
        );
        let free = run(&inst, psi, Stop::Count(4), search(None), &mut Scrambled(5));
        assert_eq!(zero.set, plain.set);
        assert_eq!(zero.mg.to_bits(), plain.mg.to_bits());
        assert_eq!(zero.cut, Some(Cut::Budget));
        assert_eq!(zero.lp_solves, plain.lp_solves);
        assert_eq!(free.cut, None);
        assert!(free.lp_solves > plain.lp_solves);
        assert!(free.mg <= plain.mg);
    }
}

#[test]
fn lp_basis_restores_the_solver_exactly() {
    let inst = Instance::new(37, 80, 8, 4);
    let plant = inst.plant();
    for psi in &inst.psis {
        let mut a = LpSolver::new();
        a.solve(&plant, psi, &[2, 5]).unwrap();
        a.add(&plant, psi, 0).unwrap();
        let snap = a.basis().unwrap();
        assert_eq!(snap.set(), &[2, 5, 0]);
        let mut b = LpSolver::new();
        b.restore(&plant, psi, &snap).unwrap();
        assert_eq!(a.mg().to_bits(), b.mg().to_bits());
        assert!(a
            .delta()
            .iter()
            .zip(b.delta())
            .all(|(x, y)| x.to_bits() == y.to_bits()));
        a.add(&plant, psi, 7).unwrap();
        b.add(&plant, psi, 7).unwrap();
        assert_eq!(a.mg().to_bits(), b.mg().to_bits());
        let (mut fa, mut fb) = ([0.0; 8], [0.0; 8]);
        a.forces_full(&mut fa);
        b.forces_full(&mut fb);
        assert_eq!(fa.map(f64::to_bits), fb.map(f64::to_bits));
        // A snapshot for a bigger plant is refused.
        let small = Plant::new(
            inst.n,
            4,
            &inst.u[..inst.n * 4],
            &inst.lo[..4],
            &inst.hi[..4],
        )
        .unwrap();
        assert!(b.restore(&small, psi, &snap).is_err());
        // An unsolved solver has no snapshot.
        assert!(LpSolver::<f64>::new().basis().is_none());
    }
}

#[test]
fn the_f32_workspace_fits_the_controller_budget() {
    // Two LP solvers, one projection state, 2 x 16 beam nodes, the duplicate list: the
    // controller's RAM budget (96 KB in all) leaves it about 56 KB.
    let bytes = core::mem::size_of::<PlannerWorkspace<f32>>();
    eprintln!("PlannerWorkspace<f32>: {bytes} B");
    assert!(bytes <= 56_000, "{bytes} B");
    let node = core::mem::size_of::<sapo_core::lp::LpBasis<f32>>();
    assert!(node <= 176, "a beam node's LP basis takes {node} B");
}
