//! The reference LP: the max-gap force LP (eq. 6) solved by clarabel, a general-purpose
//! interior-point solver, in f64. Used to verify the core's active-set solver and as the
//! baseline of `sapo bench lp`; never on the control path.
//!
//! The variables are the same scaled forces `x_j in [-1, 1]` as the core's plus `d`, so the two
//! solve the same well-conditioned problem.
#![allow(non_snake_case)]

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use sapo_core::plant::Plant;

/// Why the reference solve failed.
#[derive(Debug, thiserror::Error)]
pub enum ReferenceError {
    /// clarabel did not reach an optimal (or almost optimal) status.
    #[error("clarabel: {0}")]
    Status(String),
    /// Bad input.
    #[error("reference LP: {0}")]
    Input(String),
}

/// A reference solution: the max gap and the forces (lbf, in the order of the set).
#[derive(Clone, Debug)]
pub struct ReferenceSolution {
    /// `max |psi + U F|` at clarabel's forces.
    pub mg: f64,
    /// clarabel's objective value `d`.
    pub objective: f64,
    /// Forces in lbf, one per member of the set.
    pub forces: Vec<f64>,
}

/// A prepared clarabel problem for one `(plant, psi, set)`.
pub struct ReferenceLp {
    solver: DefaultSolver<f64>,
    scale: Vec<(f64, f64)>,
}

impl std::fmt::Debug for ReferenceLp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ReferenceLp")
            .field("k", &self.scale.len())
            .finish()
    }
}

impl ReferenceLp {
    /// Builds the problem (the setup cost is part of a solve in benchmarks only if the caller
    /// times it).
    pub fn new(plant: &Plant<f64>, psi: &[f64], set: &[u8]) -> Result<Self, ReferenceError> {
        plant
            .check_psi(psi)
            .map_err(|e| ReferenceError::Input(e.to_string()))?;
        let n = plant.n();
        let k = set.len();
        let mut scale = Vec::with_capacity(k);
        let mut offset = psi.to_vec();
        for &e in set {
            if e as usize >= plant.m() {
                return Err(ReferenceError::Input(format!("actuator {e} out of range")));
            }
            let (lo, hi) = plant.bounds(e as usize);
            let (c, h) = ((lo + hi) / 2.0, (hi - lo) / 2.0);
            for (o, &u) in offset.iter_mut().zip(plant.column(e as usize)) {
                *o += c * u;
            }
            scale.push((c, h));
        }
        // Rows: [A, -1] z <= -psi', [-A, -1] z <= psi', x <= 1, -x <= 1.
        let rows = 2 * n + 2 * k;
        let mut colptr = Vec::with_capacity(k + 2);
        let mut rowval = Vec::new();
        let mut nzval = Vec::new();
        colptr.push(0);
        for (j, &e) in set.iter().enumerate() {
            let h = scale[j].1;
            for (i, &u) in plant.column(e as usize).iter().enumerate() {
                rowval.push(i);
                nzval.push(h * u);
            }
            for (i, &u) in plant.column(e as usize).iter().enumerate() {
                rowval.push(n + i);
                nzval.push(-h * u);
            }
            rowval.push(2 * n + j);
            nzval.push(1.0);
            rowval.push(2 * n + k + j);
            nzval.push(-1.0);
            colptr.push(rowval.len());
        }
        for i in 0..2 * n {
            rowval.push(i);
            nzval.push(-1.0);
        }
        colptr.push(rowval.len());
        let A = CscMatrix::new(rows, k + 1, colptr, rowval, nzval);
        let mut b = Vec::with_capacity(rows);
        b.extend(offset.iter().map(|v| -v));
        b.extend(offset.iter().copied());
        b.extend(std::iter::repeat_n(1.0, 2 * k));
        let P = CscMatrix::zeros((k + 1, k + 1));
        let mut q = vec![0.0; k + 1];
        q[k] = 1.0;
        let cones = [SupportedConeT::NonnegativeConeT(rows)];
        let settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .tol_gap_abs(1e-10)
            .tol_gap_rel(1e-10)
            .tol_feas(1e-10)
            .build()
            .map_err(|e| ReferenceError::Input(format!("settings: {e:?}")))?;
        let solver = DefaultSolver::new(&P, &q, &A, &b, &cones, settings)
            .map_err(|e| ReferenceError::Input(format!("setup: {e:?}")))?;
        Ok(ReferenceLp { solver, scale })
    }

    /// Solves and returns the solution.
    pub fn solve(
        &mut self,
        plant: &Plant<f64>,
        psi: &[f64],
        set: &[u8],
    ) -> Result<ReferenceSolution, ReferenceError> {
        self.solver.solve();
        let st = self.solver.solution.status;
        if !matches!(st, SolverStatus::Solved | SolverStatus::AlmostSolved) {
            return Err(ReferenceError::Status(format!("{st:?}")));
        }
        let k = self.scale.len();
        let x = &self.solver.solution.x;
        let forces: Vec<f64> = (0..k)
            .map(|j| {
                let (c, h) = self.scale[j];
                (c + h * x[j].clamp(-1.0, 1.0)).clamp(
                    plant.bounds(set[j] as usize).0,
                    plant.bounds(set[j] as usize).1,
                )
            })
            .collect();
        let mut delta = psi.to_vec();
        for (j, &e) in set.iter().enumerate() {
            for (d, &u) in delta.iter_mut().zip(plant.column(e as usize)) {
                *d += u * forces[j];
            }
        }
        let mg = delta.iter().fold(0.0f64, |a, &v| a.max(v.abs()));
        Ok(ReferenceSolution {
            mg,
            objective: x[k],
            forces,
        })
    }
}

/// One-shot reference solve.
pub fn solve_reference(
    plant: &Plant<f64>,
    psi: &[f64],
    set: &[u8],
) -> Result<ReferenceSolution, ReferenceError> {
    ReferenceLp::new(plant, psi, set)?.solve(plant, psi, set)
}
