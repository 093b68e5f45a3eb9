//! A property campaign for the core's max-gap LP ([`sapo_core::lp::LpSolver`]): seeded instance
//! families built to hit scale and degeneracy (duplicate, zero, negated and scaled columns,
//! rank-deficient `U`, tied `|psi|`, `psi` in the range of `U`, `psi = 0`, tiny `n`, `U` and/or
//! `psi` scaled by 1e-8..1e8, asymmetric and one-sided bounds, the real data and its rounded
//! variants), each instance solved by the core in f64 and f32, cold and warm, and checked by the
//! core's certificate ([`sapo_core::lp::cert::certify`]) and against clarabel.
//!
//! # Checks and tolerances
//! Every figure is relative to the instance's own scale
//! `S = max(|psi|_inf, max_{j in set} h_j |U_j|_inf)` (`h_j` the half-range of the force bounds:
//! the largest change of the gap one actuator can make), so a family scaled by 1e8 is held to the
//! same standard as the real data.
//!
//! - **Reference:** clarabel (f64) on the instance divided by `S` (the same LP, its optimum times
//!   `S`); `ref` below is the max gap at clarabel's clamped forces, an upper bound on the optimum.
//! - **Wrong answer:** a successful core solve whose forces, evaluated in f64 on the f64 instance,
//!   leave a bound (the bounds of the instance in the solver's precision) or give a max gap above `ref + rel ref + abs S` (f64: `rel = 1e-7`,
//!   `abs = 1e-9`; f32: `rel = 1e-4`, `abs = 1e-5`, the f32 instance being the f64 one rounded).
//! - **Relative error vs clarabel:** `|mg - ref| / max(ref, floor S)`, `floor` = 1e-6 for f64
//!   (clarabel's own accuracy is about `1e-8` of the scale) and 1e-4 for f32 (the f32 instance
//!   differs from the f64 one by `~1e-7 S` per entry), so an optimum near zero is measured against
//!   `floor S`. The certified gap in the table is relative to `max(mg, floor S)` likewise.
//! - **Certificate:** `certify` must exist and pass `is_optimal(rel,
//!   abs S, sign max(1, A_max))` with f64 `(1e-9, 1e-12, 1e-9)` and f32 `(1e-4, 1e-5, 1e-4)`
//!   (`A_max = max h_j |U_ij|`: the bound multipliers are in the units of the gap per unit scaled
//!   force, the row multipliers sum to 1), and no constraint may be violated by more than
//!   `1e-12 S` (f64) or `1e-5 S` (f32). For an f32 solve the certificate is computed in f64 on
//!   the f64 instance for the f32 solution (its working set and forces, through
//!   [`sapo_core::lp::LpBasis::convert`] and `restore`): it proves the forces the controller
//!   would command near-optimal. Where the f32 working set is not an optimal basis at f64
//!   precision (a degenerate vertex: many tied rows, the working set's conditioning beyond
//!   `1 / eps_f32`, so f32 cannot tell its multipliers' signs) although the forces are optimal,
//!   the **point certificate** takes over: the Lagrangian bound of any nonnegative row weights
//!   is a lower bound on the optimum (weak duality), so the multipliers of an f64 solve started
//!   at the f32 forces bound it, and the f32 forces pass when their max gap is within
//!   `rel mg + abs S` of that bound; the table counts these ("of which f32 basis only").
//!   The table also counts the certificate computed in f32 on the
//!   f32 instance ("own precision"), whose elimination in f32 on an ill-conditioned working set
//!   can fail where the solution is good.
//! - **Solver error:** any `Err` of `solve`, `add` or `restore`, counted by kind. Every family
//!   here has an optimum (the LP is feasible at `F = 0` and bounded below by 0), so every error
//!   is a failure.
//!
//! Modes: **cold** is one `solve` of the whole set; **warm** is the episode's path: `solve` of
//! the empty set, then `add` of each member in order, with the solution before the last `add`
//! taken through [`sapo_core::lp::LpSolver::basis`] and [`sapo_core::lp::LpSolver::restore`] into
//! a fresh solver (as the planner's beam does). A warm run checks its final solve.

use crate::reference::solve_reference;
use crate::Instance;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sapo_core::lp::cert::certify;
use sapo_core::lp::{LpError, LpSolver};
use sapo_core::plant::Plant;
use sapo_core::real::Real;
use std::fmt::Write as _;

/// One family of instances.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Family {
    /// Smooth correlated columns (elastic-ring-like), smooth psi of order 1.
    Smooth,
    /// Two identical columns in the set.
    Duplicate,
    /// One to three all-zero columns in the set.
    Zero,
    /// A column and its negative in the set.
    Negated,
    /// A column and a scaled copy of it (factor +-0.1..10) in the set.
    ScaledColumns,
    /// `U = L R` of rank 1..k-1 below the set size.
    RankDeficient,
    /// Half the entries of psi share one `|value|`, the rest on a few levels.
    TiedPsi,
    /// `psi = -U_S F` for forces inside the bounds: optimum 0.
    PsiInRange,
    /// `psi = 0`: optimum 0 at `F = 0`.
    PsiZero,
    /// `n` of 1 to 4 gap components.
    TinyN,
    /// `U` scaled by 1e-8..1e-1.
    ScaleUSmall,
    /// `U` scaled by 1e1..1e8.
    ScaleULarge,
    /// `psi` scaled by 1e-8..1e-1.
    ScalePsiSmall,
    /// `psi` scaled by 1e1..1e8.
    ScalePsiLarge,
    /// `U` and `psi` scaled by the same 1e-8..1e-1.
    ScaleBothSmall,
    /// `U` and `psi` scaled by the same 1e1..1e8.
    ScaleBothLarge,
    /// Asymmetric force bounds, some one-sided (`lo = 0` or `hi = 0`).
    Asymmetric,
    /// The real surrogate with training pairs' psi and random sets.
    Real,
    /// The real data with `U` and `psi` rounded to 2-4 significant digits.
    RealRounded,
}

impl Family {
    /// Every family, in table order.
    pub const ALL: [Family; 19] = [
        Family::Smooth,
        Family::Duplicate,
        Family::Zero,
        Family::Negated,
        Family::ScaledColumns,
        Family::RankDeficient,
        Family::TiedPsi,
        Family::PsiInRange,
        Family::PsiZero,
        Family::TinyN,
        Family::ScaleUSmall,
        Family::ScaleULarge,
        Family::ScalePsiSmall,
        Family::ScalePsiLarge,
        Family::ScaleBothSmall,
        Family::ScaleBothLarge,
        Family::Asymmetric,
        Family::Real,
        Family::RealRounded,
    ];

    /// Short name for the table.
    pub fn name(self) -> &'static str {
        match self {
            Family::Smooth => "smooth",
            Family::Duplicate => "duplicate cols",
            Family::Zero => "zero cols",
            Family::Negated => "negated cols",
            Family::ScaledColumns => "scaled cols",
            Family::RankDeficient => "rank-deficient U",
            Family::TiedPsi => "tied |psi|",
            Family::PsiInRange => "psi in range(U)",
            Family::PsiZero => "psi = 0",
            Family::TinyN => "tiny n",
            Family::ScaleUSmall => "U x 1e-8..1e-1",
            Family::ScaleULarge => "U x 1e1..1e8",
            Family::ScalePsiSmall => "psi x 1e-8..1e-1",
            Family::ScalePsiLarge => "psi x 1e1..1e8",
            Family::ScaleBothSmall => "both x 1e-8..1e-1",
            Family::ScaleBothLarge => "both x 1e1..1e8",
            Family::Asymmetric => "asymmetric bounds",
            Family::Real => "real data",
            Family::RealRounded => "real rounded",
        }
    }

    /// The family of a short name ([`Family::name`]).
    pub fn from_name(name: &str) -> Option<Family> {
        Family::ALL.into_iter().find(|f| f.name() == name)
    }

    /// Whether the family draws on the real data.
    pub fn needs_data(self) -> bool {
        matches!(self, Family::Real | Family::RealRounded)
    }
}

/// One LP instance: the plant (column-major `U`), psi and the set in add order.
#[derive(Clone, Debug)]
pub struct Case {
    /// Gap components.
    pub n: usize,
    /// Actuators.
    pub m: usize,
    /// Column-major `n x m`.
    pub u: Vec<f64>,
    /// Initial gap.
    pub psi: Vec<f64>,
    /// Lower bounds.
    pub lo: Vec<f64>,
    /// Upper bounds.
    pub hi: Vec<f64>,
    /// The set, in the order the warm path adds it.
    pub set: Vec<u8>,
}

fn smooth_u(rng: &mut ChaCha8Rng, n: usize, m: usize) -> Vec<f64> {
    let mut u = vec![0.0; n * m];
    for j in 0..m {
        let scale = 5e-5 * 100f64.powf(rng.gen::<f64>());
        let centre = rng.gen::<f64>() * n as f64;
        let width = 1.0 + rng.gen::<f64>() * n as f64 / 3.0;
        let phase = rng.gen::<f64>() * std::f64::consts::TAU;
        for i in 0..n {
            let t = (i as f64 - centre) / width;
            u[j * n + i] = scale * ((-t * t).exp() + 0.3 * (i as f64 * 0.05 + phase).sin());
        }
    }
    u
}

fn smooth_psi(rng: &mut ChaCha8Rng, n: usize) -> Vec<f64> {
    let mut psi = vec![0.0; n];
    for k in 1..6 {
        let a = rng.gen::<f64>() - 0.5;
        let ph = rng.gen::<f64>() * std::f64::consts::TAU;
        for (i, p) in psi.iter_mut().enumerate() {
            *p += a * (k as f64 * i as f64 * std::f64::consts::TAU / n.max(1) as f64 + ph).cos();
        }
    }
    for p in psi.iter_mut() {
        *p += 0.01 * (rng.gen::<f64>() - 0.5);
    }
    psi
}

fn random_set(rng: &mut ChaCha8Rng, m: usize, k: usize, must: &[u8]) -> Vec<u8> {
    let mut all: Vec<u8> = (0..m as u8).filter(|e| !must.contains(e)).collect();
    for i in 0..all.len() {
        let j = rng.gen_range(i..all.len());
        all.swap(i, j);
    }
    let mut set = must.to_vec();
    set.extend(all.into_iter().take(k.saturating_sub(must.len())));
    // Shuffle so the special columns enter at random points of the warm path.
    for i in 0..set.len() {
        let j = rng.gen_range(i..set.len());
        set.swap(i, j);
    }
    set
}

fn round_sig(v: f64, digits: i32) -> f64 {
    if v == 0.0 || !v.is_finite() {
        return v;
    }
    let e = v.abs().log10().floor() as i32;
    let q = 10f64.powi(digits - 1 - e);
    (v * q).round() / q
}

/// The real data a campaign draws on: the surrogate and the training pairs' psi.
#[derive(Clone, Debug)]
pub struct RealData {
    n: usize,
    m: usize,
    u: Vec<f64>,
    lo: Vec<f64>,
    hi: Vec<f64>,
    psis: Vec<Vec<f64>>,
}

impl RealData {
    /// The surrogate and the training pairs of `inst` (test pairs are never used here).
    pub fn from_instance(inst: &Instance) -> Option<RealData> {
        let psis: Vec<Vec<f64>> = inst
            .pairs_of(Some(crate::Split::Train))
            .into_iter()
            .map(|p| p.psi.clone())
            .collect();
        if psis.is_empty() {
            return None;
        }
        let s = &inst.surrogate;
        Some(RealData {
            n: s.n,
            m: s.m,
            u: s.u.clone(),
            lo: s.lo.clone(),
            hi: s.hi.clone(),
            psis,
        })
    }
}

/// Builds instance `index` of `family` for `seed` (deterministic). `None` for the real families
/// without data.
pub fn make_case(family: Family, seed: u64, index: u64, real: Option<&RealData>) -> Option<Case> {
    let mut rng = ChaCha8Rng::seed_from_u64(
        seed ^ (family as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
            ^ index.wrapping_mul(0xD6E8_FEB8_6659_FD93),
    );
    let m = 18usize;
    let big_n = 354usize;
    let k = rng.gen_range(1..=m);
    let bounds = (vec![-1000.0; m], vec![1000.0; m]);
    let case = |n: usize, u: Vec<f64>, psi: Vec<f64>, set: Vec<u8>| Case {
        n,
        m,
        u,
        psi,
        lo: bounds.0.clone(),
        hi: bounds.1.clone(),
        set,
    };
    Some(match family {
        Family::Smooth => {
            let u = smooth_u(&mut rng, big_n, m);
            let psi = smooth_psi(&mut rng, big_n);
            let set = random_set(&mut rng, m, k, &[]);
            case(big_n, u, psi, set)
        }
        Family::Duplicate | Family::Negated | Family::ScaledColumns => {
            let mut u = smooth_u(&mut rng, big_n, m);
            let psi = smooth_psi(&mut rng, big_n);
            let a = rng.gen_range(0..m);
            let b = (a + rng.gen_range(1..m)) % m;
            let f = match family {
                Family::Duplicate => 1.0,
                Family::Negated => -1.0,
                _ => {
                    let s = 10f64.powf(rng.gen_range(-1.0..1.0));
                    if rng.gen::<bool>() {
                        s
                    } else {
                        -s
                    }
                }
            };
            for i in 0..big_n {
                u[b * big_n + i] = f * u[a * big_n + i];
            }
            let set = random_set(&mut rng, m, k.max(2), &[a as u8, b as u8]);
            case(big_n, u, psi, set)
        }
        Family::Zero => {
            let mut u = smooth_u(&mut rng, big_n, m);
            let psi = smooth_psi(&mut rng, big_n);
            let z = rng.gen_range(1..=3usize);
            let mut must = Vec::new();
            while must.len() < z {
                let e = rng.gen_range(0..m) as u8;
                if !must.contains(&e) {
                    must.push(e);
                }
            }
            for &e in &must {
                for i in 0..big_n {
                    u[e as usize * big_n + i] = 0.0;
                }
            }
            let set = random_set(&mut rng, m, k.max(z), &must);
            case(big_n, u, psi, set)
        }
        Family::RankDeficient => {
            let k = k.max(2);
            let r = rng.gen_range(1..k);
            let l = smooth_u(&mut rng, big_n, r);
            let mut u = vec![0.0; big_n * m];
            for j in 0..m {
                for q in 0..r {
                    let c = rng.gen_range(-1.0..1.0);
                    for i in 0..big_n {
                        u[j * big_n + i] += c * l[q * big_n + i];
                    }
                }
            }
            let psi = smooth_psi(&mut rng, big_n);
            let set = random_set(&mut rng, m, k, &[]);
            case(big_n, u, psi, set)
        }
        Family::TiedPsi => {
            let u = smooth_u(&mut rng, big_n, m);
            let a = rng.gen_range(0.1..1.0);
            let levels = [a, 0.5 * a, 0.25 * a];
            let psi: Vec<f64> = (0..big_n)
                .map(|_| {
                    let l = if rng.gen::<bool>() {
                        levels[0]
                    } else {
                        levels[rng.gen_range(0..3)]
                    };
                    if rng.gen::<bool>() {
                        l
                    } else {
                        -l
                    }
                })
                .collect();
            let set = random_set(&mut rng, m, k, &[]);
            case(big_n, u, psi, set)
        }
        Family::PsiInRange => {
            let u = smooth_u(&mut rng, big_n, m);
            let set = random_set(&mut rng, m, k, &[]);
            let mut psi = vec![0.0; big_n];
            for &e in &set {
                let f = rng.gen_range(-500.0..500.0);
                for i in 0..big_n {
                    psi[i] -= u[e as usize * big_n + i] * f;
                }
            }
            case(big_n, u, psi, set)
        }
        Family::PsiZero => {
            let u = smooth_u(&mut rng, big_n, m);
            let set = random_set(&mut rng, m, k, &[]);
            case(big_n, u, vec![0.0; big_n], set)
        }
        Family::TinyN => {
            let n = rng.gen_range(1..=4usize);
            let u: Vec<f64> = (0..n * m)
                .map(|_| rng.gen_range(-1.0..1.0) * 1e-3 * 10f64.powf(rng.gen_range(-1.0..1.0)))
                .collect();
            let psi: Vec<f64> = (0..n).map(|_| rng.gen_range(-3.0..3.0)).collect();
            let set = random_set(&mut rng, m, k, &[]);
            case(n, u, psi, set)
        }
        Family::ScaleUSmall
        | Family::ScaleULarge
        | Family::ScalePsiSmall
        | Family::ScalePsiLarge
        | Family::ScaleBothSmall
        | Family::ScaleBothLarge => {
            let mut u = smooth_u(&mut rng, big_n, m);
            let mut psi = smooth_psi(&mut rng, big_n);
            let small = matches!(
                family,
                Family::ScaleUSmall | Family::ScalePsiSmall | Family::ScaleBothSmall
            );
            let e = if small {
                rng.gen_range(-8..=-1)
            } else {
                rng.gen_range(1..=8)
            };
            let s = 10f64.powi(e) * 10f64.powf(rng.gen_range(-0.5..0.5));
            if matches!(
                family,
                Family::ScaleUSmall
                    | Family::ScaleULarge
                    | Family::ScaleBothSmall
                    | Family::ScaleBothLarge
            ) {
                u.iter_mut().for_each(|v| *v *= s);
            }
            if matches!(
                family,
                Family::ScalePsiSmall
                    | Family::ScalePsiLarge
                    | Family::ScaleBothSmall
                    | Family::ScaleBothLarge
            ) {
                psi.iter_mut().for_each(|v| *v *= s);
            }
            let set = random_set(&mut rng, m, k, &[]);
            case(big_n, u, psi, set)
        }
        Family::Asymmetric => {
            let u = smooth_u(&mut rng, big_n, m);
            let psi = smooth_psi(&mut rng, big_n);
            let mut lo = Vec::with_capacity(m);
            let mut hi = Vec::with_capacity(m);
            for _ in 0..m {
                let mut l = -1000.0 * rng.gen_range(0.05..1.5);
                let mut h = 1000.0 * rng.gen_range(0.05..1.5);
                match rng.gen_range(0..6) {
                    0 => l = 0.0,
                    1 => h = 0.0,
                    _ => {}
                }
                if l == 0.0 && h == 0.0 {
                    h = 100.0;
                }
                lo.push(l);
                hi.push(h);
            }
            let set = random_set(&mut rng, m, k, &[]);
            Case {
                n: big_n,
                m,
                u,
                psi,
                lo,
                hi,
                set,
            }
        }
        Family::Real | Family::RealRounded => {
            let r = real?;
            let mut u = r.u.clone();
            let mut psi = r.psis[rng.gen_range(0..r.psis.len())].clone();
            if family == Family::RealRounded {
                let d = rng.gen_range(2..=4);
                u.iter_mut().for_each(|v| *v = round_sig(*v, d));
                psi.iter_mut().for_each(|v| *v = round_sig(*v, d));
            }
            let k = rng.gen_range(1..=r.m);
            let set = random_set(&mut rng, r.m, k, &[]);
            Case {
                n: r.n,
                m: r.m,
                u,
                psi,
                lo: r.lo.clone(),
                hi: r.hi.clone(),
                set,
            }
        }
    })
}

/// Kind of a solver error, for the table.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ErrKind {
    /// [`LpError::Singular`].
    Singular,
    /// [`LpError::IterationLimit`].
    IterationLimit,
    /// Any other error (input rejected, ...).
    Other,
}

impl From<LpError> for ErrKind {
    fn from(e: LpError) -> Self {
        match e {
            LpError::Singular => ErrKind::Singular,
            LpError::IterationLimit => ErrKind::IterationLimit,
            _ => ErrKind::Other,
        }
    }
}

/// The outcome of one core solve, checked.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Outcome {
    /// The solver returned an error.
    Error(ErrKind),
    /// The solver returned a solution.
    Solved {
        /// Above clarabel beyond tolerance, or out of bounds.
        wrong: bool,
        /// The certificate (in f64 on the f64 instance) is missing or fails: for an f32 solve,
        /// neither the f32 working set's multipliers nor those of an f64 re-solve started at
        /// the f32 forces bound the optimum to within the tolerance of the f32 forces' max gap.
        cert_fail: bool,
        /// The f32 working set's own certificate (in f64) fails: the working set is not an
        /// optimal basis at f64 precision, whatever the forces (always `cert_fail` for f64).
        basis_cert_fail: bool,
        /// The certificate in the solver's own precision is missing or fails.
        native_cert_fail: bool,
        /// `|mg - ref| / max(ref, floor S)`.
        rel_err: f64,
        /// Certified gap relative to `max(mg, floor S)`.
        cert_gap: f64,
        /// Max gap of the core's forces (f64 on the f64 instance).
        mg: f64,
        /// Smallest multiplier of the f64 certificate (`NaN` without one).
        min_multiplier: f64,
    },
}

impl Outcome {
    /// What failed, if anything: the solver error, or the first failed check.
    pub fn failure(&self) -> Option<&'static str> {
        match *self {
            Outcome::Error(ErrKind::Singular) => Some("Singular"),
            Outcome::Error(ErrKind::IterationLimit) => Some("IterationLimit"),
            Outcome::Error(ErrKind::Other) => Some("other error"),
            Outcome::Solved { wrong: true, .. } => Some("wrong"),
            Outcome::Solved {
                cert_fail: true, ..
            } => Some("cert"),
            Outcome::Solved {
                basis_cert_fail: true,
                ..
            } => Some("cert (f32 basis)"),
            Outcome::Solved {
                native_cert_fail: true,
                ..
            } => Some("cert (own precision)"),
            Outcome::Solved { .. } => None,
        }
    }
}

/// One failed check, kept so that it can be rerun ([`make_case`] with the family, seed and
/// index).
#[derive(Clone, Debug, serde::Serialize)]
pub struct Failure {
    /// Family name.
    pub family: String,
    /// Configuration ([`CONFIGS`] name).
    pub config: &'static str,
    /// Instance index within the family.
    pub index: u64,
    /// What failed ([`Outcome::failure`]).
    pub what: &'static str,
    /// Set size.
    pub k: usize,
    /// The core's max gap (`NaN` on a solver error).
    pub mg: f64,
    /// clarabel's.
    pub reference: f64,
    /// The instance's scale `S`.
    pub scale: f64,
    /// Certified relative gap (`NaN` on a solver error).
    pub cert_gap: f64,
    /// Smallest multiplier of the f64 certificate (`NaN` without one).
    pub min_multiplier: f64,
}

/// At most this many failures are kept in a [`Report`].
pub const MAX_FAILURES: usize = 1000;

/// Precision and start of a solve: f64/f32 x cold/warm.
pub const CONFIGS: [(&str, bool, bool); 4] = [
    ("f64 cold", false, false),
    ("f64 warm", false, true),
    ("f32 cold", true, false),
    ("f32 warm", true, true),
];

struct Tols {
    wrong_rel: f64,
    wrong_abs: f64,
    cert_rel: f64,
    cert_abs: f64,
    sign: f64,
    viol: f64,
    floor: f64,
}

const TOL64: Tols = Tols {
    wrong_rel: 1e-7,
    wrong_abs: 1e-9,
    cert_rel: 1e-9,
    cert_abs: 1e-12,
    sign: 1e-9,
    viol: 1e-12,
    floor: 1e-6,
};
const TOL32: Tols = Tols {
    wrong_rel: 1e-4,
    wrong_abs: 1e-5,
    cert_rel: 1e-4,
    cert_abs: 1e-5,
    sign: 1e-4,
    viol: 1e-5,
    floor: 1e-4,
};

fn run_core<T: Real>(
    plant: &Plant<T>,
    psi: &[T],
    set: &[u8],
    warm: bool,
) -> Result<LpSolver<T>, LpError> {
    let mut lp = LpSolver::<T>::new();
    if !warm {
        lp.solve(plant, psi, set)?;
        return Ok(lp);
    }
    lp.solve(plant, psi, &[])?;
    for (q, &e) in set.iter().enumerate() {
        if q + 1 == set.len() && q > 0 {
            let b = lp.basis().ok_or(LpError::NotSolved)?;
            let mut fresh = LpSolver::<T>::new();
            fresh.restore(plant, psi, &b)?;
            lp = fresh;
        }
        lp.add(plant, psi, e)?;
    }
    Ok(lp)
}

/// Scale `S` of an instance (see the module docs) and `A_max`.
fn scales(c: &Case) -> (f64, f64) {
    let pmax = c.psi.iter().fold(0f64, |a, v| a.max(v.abs()));
    let mut amax = 0f64;
    for &e in &c.set {
        let e = e as usize;
        let h = 0.5 * (c.hi[e] - c.lo[e]);
        for i in 0..c.n {
            amax = amax.max(h * c.u[e * c.n + i].abs());
        }
    }
    (pmax.max(amax), amax)
}

/// clarabel's max gap on the instance divided by `S`, times `S`.
fn reference_mg(c: &Case, s: f64) -> Result<f64, String> {
    if s == 0.0 {
        return Ok(0.0);
    }
    let u: Vec<f64> = c.u.iter().map(|v| v / s).collect();
    let psi: Vec<f64> = c.psi.iter().map(|v| v / s).collect();
    let plant = Plant::new(c.n, c.m, &u, &c.lo, &c.hi).map_err(|e| e.to_string())?;
    let r = solve_reference(&plant, &psi, &c.set).map_err(|e| e.to_string())?;
    Ok(r.mg * s)
}

fn check<T: Real>(
    c: &Case,
    f32_mode: bool,
    warm: bool,
    s: f64,
    amax: f64,
    reference: f64,
) -> Outcome {
    let tol = if f32_mode { &TOL32 } else { &TOL64 };
    let u: Vec<T> = c.u.iter().map(|&v| T::from_f64(v)).collect();
    let lo: Vec<T> = c.lo.iter().map(|&v| T::from_f64(v)).collect();
    let hi: Vec<T> = c.hi.iter().map(|&v| T::from_f64(v)).collect();
    let psi: Vec<T> = c.psi.iter().map(|&v| T::from_f64(v)).collect();
    let Ok(plant) = Plant::new(c.n, c.m, &u, &lo, &hi) else {
        return Outcome::Error(ErrKind::Other);
    };
    let lp = match run_core(&plant, &psi, &c.set, warm) {
        Ok(lp) => lp,
        Err(e) => return Outcome::Error(e.into()),
    };
    // Forces evaluated in f64 on the f64 instance.
    let mut delta = c.psi.clone();
    let mut out_of_bounds = false;
    for (j, &e) in lp.set().iter().enumerate() {
        let fj = lp.force(j);
        let (l, h) = plant.bounds(e as usize);
        if !(fj >= l && fj <= h) {
            out_of_bounds = true;
        }
        let f = fj.to_f64();
        let e = e as usize;
        for i in 0..c.n {
            delta[i] += c.u[e * c.n + i] * f;
        }
    }
    let mg = delta.iter().fold(0f64, |a, v| a.max(v.abs()));
    let wrong = out_of_bounds
        || lp.set() != c.set.as_slice()
        || mg.is_nan()
        || mg > reference + tol.wrong_rel * reference + tol.wrong_abs * s;
    let floor = (tol.floor * s).max(f64::MIN_POSITIVE);
    let rel_err = (mg - reference).abs() / reference.max(floor);
    let judge = |ct: Option<sapo_core::lp::cert::Certificate<f64>>| match ct {
        None => (true, f64::INFINITY),
        Some(ct) => {
            let ok = ct.is_optimal(tol.cert_rel, tol.cert_abs * s, tol.sign * amax.max(1.0))
                && ct.max_violation <= tol.viol * s;
            (!ok, ct.gap / ct.mg.max(floor))
        }
    };
    let widen = |ct: sapo_core::lp::cert::Certificate<T>| sapo_core::lp::cert::Certificate {
        mg: ct.mg.to_f64(),
        dual_bound: ct.dual_bound.to_f64(),
        gap: ct.gap.to_f64(),
        min_multiplier: ct.min_multiplier.to_f64(),
        max_free_multiplier: ct.max_free_multiplier.to_f64(),
        max_active_slack: ct.max_active_slack.to_f64(),
        max_violation: ct.max_violation.to_f64(),
    };
    // In the solver's precision.
    let (native_fail, native_gap) = judge(certify(&lp, &plant, &psi).map(widen));
    let mut min_multiplier = f64::NAN;
    // The same solution (forces and working set) certified in f64 on the f64 instance.
    let (cert_fail, basis_cert_fail, cert_gap) = if f32_mode {
        let Ok(p64) = Plant::new(c.n, c.m, &c.u, &c.lo, &c.hi) else {
            return Outcome::Error(ErrKind::Other);
        };
        let basis = lp.basis().and_then(|b| {
            let mut l64 = LpSolver::<f64>::new();
            l64.restore(&p64, &c.psi, &b.convert::<f64>()).ok()?;
            certify(&l64, &p64, &c.psi)
        });
        if let Some(ct) = &basis {
            min_multiplier = ct.min_multiplier;
        }
        let (basis_fail, basis_gap) = judge(basis);
        if basis_fail {
            // The point certificate: the Lagrangian bound of any nonnegative row weights is a
            // lower bound on the optimum (weak duality; `certify` clips the multipliers at
            // zero), so the multipliers of an f64 solve started at the f32 forces bound it as
            // well as the f32 working set's would. The f32 forces are certified when their max
            // gap (f64, on the f64 instance) is within the tolerance of that bound.
            // A cold f64 solve is the fallback when the warm one's working set proves less.
            let forces: Vec<f64> = (0..lp.set().len()).map(|j| lp.force(j).to_f64()).collect();
            let passes = |bound: f64| {
                let gap = (mg - bound).max(0.0);
                (
                    !out_of_bounds && gap <= tol.cert_rel * mg + tol.cert_abs * s,
                    gap,
                )
            };
            let f64_bound = |warm: bool| {
                let mut l64 = LpSolver::<f64>::new();
                let r = if warm {
                    l64.solve_from(&p64, &c.psi, &c.set, &forces)
                } else {
                    l64.solve(&p64, &c.psi, &c.set)
                };
                r.ok()
                    .and_then(|()| certify(&l64, &p64, &c.psi))
                    .map_or(0.0, |ct| ct.dual_bound)
            };
            let mut bound = basis.map_or(0.0, |ct| ct.dual_bound).max(f64_bound(true));
            if !passes(bound).0 {
                bound = bound.max(f64_bound(false));
            }
            let (ok, gap) = passes(bound);
            (!ok, true, gap / mg.max(floor))
        } else {
            (false, false, basis_gap)
        }
    } else {
        if let Some(ct) = certify(&lp, &plant, &psi) {
            min_multiplier = ct.min_multiplier.to_f64();
        }
        (native_fail, native_fail, native_gap)
    };
    Outcome::Solved {
        wrong,
        cert_fail,
        basis_cert_fail,
        native_cert_fail: native_fail,
        rel_err,
        cert_gap,
        mg,
        min_multiplier,
    }
}

/// One instance checked in every configuration.
#[derive(Clone, Copy, Debug)]
pub struct Checked {
    /// The instance's scale `S`.
    pub scale: f64,
    /// clarabel's max gap.
    pub reference: f64,
    /// Per configuration, in [`CONFIGS`] order.
    pub outcomes: [Outcome; 4],
}

/// Solves and checks `c` in every configuration ([`CONFIGS`]); `None` if clarabel fails on it.
/// With [`make_case`] it reruns any instance of a report's `failures` on its own.
pub fn check_case(c: &Case) -> Option<Checked> {
    let (s, amax) = scales(c);
    let reference = reference_mg(c, s).ok()?;
    let mut outcomes = [Outcome::Error(ErrKind::Other); 4];
    for (o, &(_, f32_mode, warm)) in outcomes.iter_mut().zip(CONFIGS.iter()) {
        *o = if f32_mode {
            check::<f32>(c, true, warm, s, amax, reference)
        } else {
            check::<f64>(c, false, warm, s, amax, reference)
        };
    }
    Some(Checked {
        scale: s,
        reference,
        outcomes,
    })
}

/// One row of the family table: one family in one configuration.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct Tally {
    /// Instances.
    pub instances: u64,
    /// Wrong answers.
    pub wrong: u64,
    /// `Singular` errors.
    pub singular: u64,
    /// `IterationLimit` errors.
    pub iteration_limit: u64,
    /// Other errors.
    pub other: u64,
    /// Certificate failures (missing or failing), the certificate computed in f64 on the f64
    /// instance for the solver's forces and working set.
    pub cert_fail: u64,
    /// f32 solves whose working set alone does not certify (in f64) but whose forces the point
    /// certificate does (see [`Outcome::Solved`]); 0 for f64.
    pub basis_only_fail: u64,
    /// Certificate failures with the certificate computed in the solver's precision (the same
    /// as `cert_fail` for f64; for f32 the f32 certificate of the f32 instance).
    pub native_cert_fail: u64,
    /// Largest relative error against clarabel.
    pub max_rel_err: f64,
    /// Largest certified relative gap.
    pub max_cert_gap: f64,
}

impl Tally {
    fn add(&mut self, o: Outcome) {
        self.instances += 1;
        match o {
            Outcome::Error(ErrKind::Singular) => self.singular += 1,
            Outcome::Error(ErrKind::IterationLimit) => self.iteration_limit += 1,
            Outcome::Error(ErrKind::Other) => self.other += 1,
            Outcome::Solved {
                wrong,
                cert_fail,
                basis_cert_fail,
                native_cert_fail,
                rel_err,
                cert_gap,
                ..
            } => {
                self.wrong += wrong as u64;
                self.cert_fail += cert_fail as u64;
                self.basis_only_fail += (basis_cert_fail && !cert_fail) as u64;
                self.native_cert_fail += native_cert_fail as u64;
                self.max_rel_err = self.max_rel_err.max(rel_err);
                self.max_cert_gap = self.max_cert_gap.max(cert_gap);
            }
        }
    }

    /// Solver errors of every kind.
    pub fn errors(&self) -> u64 {
        self.singular + self.iteration_limit + self.other
    }
}

/// The campaign's results: per family, per configuration ([`CONFIGS`] order).
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct Report {
    /// Seed.
    pub seed: u64,
    /// `(family name, [tally; 4])`.
    pub rows: Vec<(String, [Tally; 4])>,
    /// Instances whose clarabel reference failed (skipped, listed by family).
    pub reference_failures: Vec<(String, u64)>,
    /// Families skipped for want of the real data.
    pub skipped: Vec<String>,
    /// The first [`MAX_FAILURES`] failed checks, in run order.
    pub failures: Vec<Failure>,
}

impl Report {
    /// Totals over all families, per configuration.
    pub fn totals(&self) -> [Tally; 4] {
        let mut t: [Tally; 4] = Default::default();
        for (_, row) in &self.rows {
            for (a, b) in t.iter_mut().zip(row) {
                a.instances += b.instances;
                a.wrong += b.wrong;
                a.singular += b.singular;
                a.iteration_limit += b.iteration_limit;
                a.other += b.other;
                a.cert_fail += b.cert_fail;
                a.basis_only_fail += b.basis_only_fail;
                a.native_cert_fail += b.native_cert_fail;
                a.max_rel_err = a.max_rel_err.max(b.max_rel_err);
                a.max_cert_gap = a.max_cert_gap.max(b.max_cert_gap);
            }
        }
        t
    }

    /// The family table as text (Markdown).
    pub fn table(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "| family | config | instances | wrong | Singular | IterationLimit | other err | cert fail | of which f32 basis only | cert fail (own precision) | max rel err vs clarabel | max cert gap |"
        );
        let _ = writeln!(
            s,
            "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
        );
        let line = |s: &mut String, name: &str, cfg: &str, t: &Tally| {
            let _ = writeln!(
                s,
                "| {name} | {cfg} | {} | {} | {} | {} | {} | {} | {} | {} | {:.1e} | {:.1e} |",
                t.instances,
                t.wrong,
                t.singular,
                t.iteration_limit,
                t.other,
                t.cert_fail,
                t.basis_only_fail,
                t.native_cert_fail,
                t.max_rel_err,
                t.max_cert_gap
            );
        };
        for (name, row) in &self.rows {
            for (q, t) in row.iter().enumerate() {
                line(&mut s, name, CONFIGS[q].0, t);
            }
        }
        for (q, t) in self.totals().iter().enumerate() {
            line(&mut s, "**all**", CONFIGS[q].0, t);
        }
        for (f, c) in &self.reference_failures {
            let _ = writeln!(
                s,
                "\nclarabel failed on {c} instance(s) of {f} (not counted)"
            );
        }
        for f in &self.skipped {
            let _ = writeln!(s, "\n{f}: skipped (no data set)");
        }
        if !self.failures.is_empty() {
            let _ = writeln!(
                s,
                "\nfailures (family, config, instance index: what, k, mg / clarabel, scale, certified gap, min multiplier); the first {} of {} kept:",
                self.failures.len().min(20),
                self.failures.len()
            );
            for f in self.failures.iter().take(20) {
                let _ = writeln!(
                    s,
                    "- {} | {} | {}: {}, k {}, {:.6e} / {:.6e}, S {:.3e}, gap {:.1e}, min mult {:.1e}",
                    f.family, f.config, f.index, f.what, f.k, f.mg, f.reference, f.scale, f.cert_gap, f.min_multiplier
                );
            }
        }
        s
    }
}

/// Runs `per_family` instances of every family (`real` enables the real-data families) on
/// every core, calling `progress` after each instance.
pub fn run_campaign(
    per_family: u64,
    seed: u64,
    real: Option<&RealData>,
    progress: impl Fn() + Sync,
) -> Report {
    run_families(
        &Family::ALL,
        per_family,
        seed,
        real,
        default_jobs(),
        progress,
    )
}

/// The default thread count of a campaign: every core (1 where that is unknown).
pub fn default_jobs() -> usize {
    crate::pool::default_threads()
}

/// [`run_campaign`] on the given families only, on `jobs` threads (at least 1). Each thread
/// takes every `jobs`-th instance; the report is merged in instance order, so it is the same
/// for any `jobs`.
pub fn run_families(
    families: &[Family],
    per_family: u64,
    seed: u64,
    real: Option<&RealData>,
    jobs: usize,
    progress: impl Fn() + Sync,
) -> Report {
    let mut rep = Report {
        seed,
        ..Default::default()
    };
    for &fam in families {
        if fam.needs_data() && real.is_none() {
            rep.skipped.push(fam.name().to_string());
            continue;
        }
        let mut row: [Tally; 4] = Default::default();
        let mut ref_fail = 0u64;
        // Per instance: `None` when the family has no instance at that index, else the set
        // size and the checked outcomes (`None` when clarabel failed).
        type Slot = Option<(usize, Option<Checked>)>;
        let run_one = |idx: u64| -> Slot {
            progress();
            let c = make_case(fam, seed, idx, real)?;
            Some((c.set.len(), check_case(&c)))
        };
        // A worker that panics (a bug in the core or the reference) re-raises it here.
        let slots: Vec<Slot> = match crate::pool::par_map(
            per_family as usize,
            jobs,
            &|idx| Ok::<_, std::convert::Infallible>(run_one(idx as u64)),
            &|_| {},
        ) {
            Ok(v) => v,
            Err(never) => match never {},
        };
        for (idx, slot) in slots.into_iter().enumerate() {
            let idx = idx as u64;
            let Some((k, checked)) = slot else {
                continue;
            };
            let Some(checked) = checked else {
                ref_fail += 1;
                continue;
            };
            let (s, reference) = (checked.scale, checked.reference);
            for (q, &o) in checked.outcomes.iter().enumerate() {
                row[q].add(o);
                if let Some(what) = o.failure() {
                    if rep.failures.len() < MAX_FAILURES {
                        let (mg, cert_gap, min_multiplier) = match o {
                            Outcome::Solved {
                                mg,
                                cert_gap,
                                min_multiplier,
                                ..
                            } => (mg, cert_gap, min_multiplier),
                            Outcome::Error(_) => (f64::NAN, f64::NAN, f64::NAN),
                        };
                        rep.failures.push(Failure {
                            family: fam.name().to_string(),
                            config: CONFIGS[q].0,
                            index: idx,
                            what,
                            k,
                            mg,
                            reference,
                            scale: s,
                            cert_gap,
                            min_multiplier,
                        });
                    }
                }
            }
        }
        if ref_fail > 0 {
            rep.reference_failures
                .push((fam.name().to_string(), ref_fail));
        }
        rep.rows.push((fam.name().to_string(), row));
    }
    rep
}
