//! The built-in fuselage model: a physics-based stand-in for the real data set, so that every
//! command runs (and every test passes) without it. It is the default source when the user
//! gives no `--data`.
//!
//! # What it models
//! One cross-section edge of a composite fuselage barrel held in an assembly fixture, seen in
//! its own plane `(y, z)`, with the geometry of the real set (Lutz et al. 2024):
//! - a circle of radius 108 in with `nodes` measurement nodes (default 177, so n = 354); node
//!   `i` at angle `theta_i` sits at `(y, z) = R (cos theta, sin theta)` (angles measured from
//!   `+y` towards `+z`, the convention of [`crate::data`]; `-90` deg is the keel);
//! - m = 18 actuator stations at `linspace(12, -192, 18)` deg on the lower arc, each pushing
//!   radially (positive force = outward), bounds +-1000 lbf.
//!
//! The nodes are placed like the real set's: the lower arc `[-192, 12]` deg carries
//! `L = 17 q` equal intervals (q intervals between two stations, so every station is a node;
//! `L = 102`, 2 deg, for 177 nodes) and the upper arc the remaining `nodes - L` equal intervals
//! (75 of 2.08 deg). Nodes are numbered clockwise (decreasing angle) from the node at +12 deg,
//! so the node list is a closed polygon; station `j` is node `j q` ([`node_layout`]).
//!
//! # The elastic model
//! The edge is a thin elastic ring: a closed polygon of straight two-node Timoshenko frame
//! elements (axial `EA`, in-plane bending `EI`, transverse shear `G A_s`; DOFs `u_y, u_z,
//! rotation` per node), the usual flat-element discretisation of a curved beam (faceting error
//! `O((2 pi / nodes)^2)`, negligible at 177 nodes). The section is the edge frame plus an
//! effective width of skin smeared into one equivalent ring; its low effective shear stiffness
//! stands for the local flexibility of the shell at a load point (it gives each station's
//! response the local kink, and so the partial independence of neighbouring columns, that the
//! real surrogate has).
//!
//! Supports follow what the real surrogate shows (its columns are largest at the crown, almost
//! zero near the keel, symmetric about `-90` deg): the barrel rests on a **cradle** at the keel,
//! a Winkler foundation (radial and tangential springs per inch of arc, with a Gaussian profile
//! of width `width_deg` around the keel, lumped to the nodes by tributary length); the rest of
//! the edge is free. The cradle restrains the three rigid-body motions, so the stiffness `K` is
//! symmetric positive definite and is factored once (Cholesky).
//!
//! The surrogate is `U = P K^-1 B`: `B` has one column per station, the unit outward radial
//! load at the station's node, and `P` keeps the `(u_y, u_z)` of every node (drops rotations),
//! interleaved like the real `psi`. `U` is exactly linear and, by Maxwell-Betti, its
//! radial-at-station block `B^T K^-1 B` is symmetric positive definite
//! ([`RingModel::radial_compliance`]).
//!
//! # Incoming shapes
//! An incoming barrel seated in the fixture deviates from nominal by:
//! - **ovalisation**, entered as its equivalent line load (the equivalent-load imperfection
//!   method): radial `p = sum_k a_k cos k theta + b_k sin k theta` and tangential
//!   `q = t sum_k c_k cos k theta + d_k sin k theta` (lbf/in) for `k = 2..=5`, coefficients
//!   `~ N(0, (rms (k/2)^-decay)^2)`, acting on the lower arc of `load_arc_deg` centred on the
//!   keel (where the barrel bears on the fixture; 220 deg covers the stations with a 8 deg
//!   margin). The seated deviation is `P K^-1 f(p, q)`. Like the real shapes, it is nearly
//!   nominal at the keel, grows towards the crown, and is dominated by a swing of the upper arc;
//! - **local waviness**: a few stress-free Gaussian bumps `c exp(-(dtheta / width)^2 / 2)` in
//!   the radial direction at uniform random angles, `c ~ N(0, bump_rms^2)`, seated in the cradle
//!   (the elastic equilibrium `K^-1 K_ring d0` of the bumped stress-free edge `d0`, with the
//!   tangent rotations `(v - w') / R` of the bumps). A bump is a geometric feature no station
//!   load reproduces: it is what keeps the all-actuator optimum above zero;
//! - a per-shape log-normal amplitude factor `exp(spread N(0, 1))` on both (the real shapes
//!   vary by a factor of ~30 in size);
//! - measurement noise `N(0, noise_std^2)` on every `y` and `z`.
//!
//! A pair is an assembly of two distinct shapes of the same split (`psi = source - target`);
//! shapes `B000..` are split into train (the first `n_train_shapes`) and test, and the pairs are
//! drawn without replacement from the ordered pairings within each split.
//!
//! # Calibration
//! The stiffness parameters were fitted (Nelder-Mead on log parameters) to the real surrogate's
//! column norms and to how well each column is reproduced by its two neighbours; the shape
//! parameters to the real test pairs' initial MG/RMSG and all-18 / 10-actuator LP optima.
//! Figures (checked in `host/tests/builtin_model.rs`, which prints both):
//!
//! | quantity | built-in (default, seed 2024) | real (fitted U) |
//! |---|---|---|
//! | column norms of `U` (in/lbf) | 5.38e-4 .. 4.46e-2 (2-8 % above real, column by column) | 5.05e-4 .. 4.36e-2 |
//! | largest entry of `U` in absolute value (in/lbf) | 4.98e-3 | 4.89e-3 |
//! | station self-compliance (in/lbf), side / keel | 3.27e-3 / 8.11e-5 | 3.18e-3 / 8.37e-5 |
//! | test pairs: mean initial MG / RMSG | 1.014 / 0.507 (seeds 1-4: 1.16 / 0.58) | 1.136 / 0.555 |
//! | all 18 actuators, LP optimum, mean MG | 0.0060, 0.60 % (seeds 1-4: 0.0071, 0.62 %) | 0.0074, 0.65 % |
//! | 10 equally spaced actuators, relative to all 18 | x1.26 (seeds 1-4: x1.39) | x1.68 |
//! | LP-greedy (add the actuator that lowers the LP optimum most), M = 3 / 5 / 10 | 0.062 / 0.033 / 0.0082 | 0.072 / 0.042 / 0.011 |
//!
//! **Note:** everything is deterministic for a seed (one ChaCha8 stream: shapes in order, then
//! train pairs, then test pairs), and no input path panics: a bad configuration is a
//! [`BuiltinError`].

use crate::problem::{Instance, Pair, Shape, Source, Split, Surrogate};
use nalgebra::{Cholesky, DMatrix, DVector, Dyn};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// Degrees of freedom per node: `u_y`, `u_z`, rotation.
const DOF: usize = 3;
/// The cradle profile is cut off beyond this many widths (where it is below 0.04 %).
const CRADLE_CUTOFF: f64 = 4.0;

/// The equivalent ring section of the edge.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RingSection {
    /// Young's modulus (psi); quasi-isotropic carbon/epoxy is 6-10 Msi.
    pub youngs_modulus: f64,
    /// Section area (in^2): frame plus effective skin.
    pub area: f64,
    /// In-plane second moment of area (in^4).
    pub inertia: f64,
    /// Transverse shear stiffness `G A_s` (lbf).
    pub shear_stiffness: f64,
}

/// The cradle the barrel rests on (a Winkler foundation on an arc around the keel).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Cradle {
    /// Centre of the cradle (deg); `-90` = the keel.
    pub center_deg: f64,
    /// Width of its Gaussian stiffness profile, one standard deviation (deg).
    pub width_deg: f64,
    /// Peak radial spring stiffness per inch of arc (lbf/in per in), at the centre.
    pub radial: f64,
    /// Peak tangential spring stiffness per inch of arc (lbf/in per in).
    pub tangential: f64,
}

/// The random model of incoming shapes (see the module docs).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ShapeModel {
    /// Lowest ovalisation order.
    pub k_min: u32,
    /// Highest ovalisation order.
    pub k_max: u32,
    /// RMS of each radial load coefficient of order `k_min` (lbf/in).
    pub mode_rms: f64,
    /// Decay exponent: order `k` has RMS `mode_rms (k / k_min)^-decay`.
    pub mode_decay: f64,
    /// Tangential load coefficients' RMS relative to the radial ones.
    pub tangential_ratio: f64,
    /// Arc (deg, centred on the cradle) on which the equivalent load acts.
    pub load_arc_deg: f64,
    /// Log-normal spread of the per-shape amplitude factor.
    pub amplitude_spread: f64,
    /// Waviness bumps per shape.
    pub bumps: usize,
    /// RMS bump height (in).
    pub bump_rms: f64,
    /// Bump width, one standard deviation (deg).
    pub bump_width_deg: f64,
    /// Measurement noise per coordinate (in).
    pub noise_std: f64,
}

/// Everything that defines a built-in instance.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BuiltinConfig {
    /// Measurement nodes (n = 2 x nodes).
    pub nodes: usize,
    /// Radius of the nominal edge (in).
    pub radius: f64,
    /// Number of actuator stations, at `linspace(12, -192, actuators)` deg.
    pub actuators: usize,
    /// Force bound per actuator (lbf).
    pub force_bound: f64,
    /// Seed of the shape generator.
    pub seed: u64,
    /// Training shapes.
    pub n_train_shapes: usize,
    /// Test shapes.
    pub n_test_shapes: usize,
    /// Training pairs.
    pub n_train_pairs: usize,
    /// Test pairs.
    pub n_test_pairs: usize,
    /// Ring section.
    pub section: RingSection,
    /// Cradle.
    pub cradle: Cradle,
    /// Shape generator.
    pub shapes: ShapeModel,
}

impl Default for BuiltinConfig {
    /// The real set's geometry and split sizes (41 + 20 shapes, 54 + 30 pairs) and the
    /// calibrated stiffness and shape parameters.
    fn default() -> Self {
        BuiltinConfig {
            nodes: crate::data::NODES,
            radius: crate::data::RADIUS,
            actuators: crate::data::ACTUATORS,
            force_bound: crate::data::FORCE_BOUND,
            seed: 2024,
            n_train_shapes: 41,
            n_test_shapes: 20,
            n_train_pairs: 54,
            n_test_pairs: 30,
            // Fitted to the real surrogate (module docs, "Calibration").
            section: RingSection {
                youngs_modulus: 1.0e7,
                area: 10.0,
                inertia: 16.0,
                shear_stiffness: 1.6e5,
            },
            cradle: Cradle {
                center_deg: -90.0,
                width_deg: 16.0,
                radial: 120.0,
                tangential: 4300.0,
            },
            shapes: ShapeModel {
                k_min: 2,
                k_max: 5,
                mode_rms: 1.5,
                mode_decay: 2.0,
                tangential_ratio: 0.5,
                load_arc_deg: 220.0,
                amplitude_spread: 0.6,
                bumps: 3,
                bump_rms: 0.007,
                bump_width_deg: 5.0,
                noise_std: 0.0007,
            },
        }
    }
}

/// A built-in configuration that cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum BuiltinError {
    /// Too few or too many nodes for the station layout or the core's capacity.
    #[error("builtin model: {nodes} nodes, need {min}..={max} for {actuators} actuators")]
    Nodes {
        /// Requested nodes.
        nodes: usize,
        /// Smallest possible.
        min: usize,
        /// Largest possible (n = 2 x nodes <= N_MAX).
        max: usize,
        /// Actuators.
        actuators: usize,
    },
    /// Actuator count outside `2..=M_MAX`.
    #[error("builtin model: {0} actuators, need 2..={max}", max = sapo_core::M_MAX)]
    Actuators(usize),
    /// A parameter that must be positive and finite (or non-negative where zero makes sense).
    #[error("builtin model: parameter {name} = {value} is out of range")]
    Parameter {
        /// The parameter.
        name: &'static str,
        /// Its value.
        value: f64,
    },
    /// The stiffness matrix is not positive definite (the cradle does not hold the ring).
    #[error("builtin model: stiffness matrix is singular (does the cradle support any node?)")]
    Singular,
    /// More pairs than distinct ordered pairings of the split's shapes.
    #[error(
        "builtin model: {requested} {split} pairs requested, only {available} distinct pairings"
    )]
    TooManyPairs {
        /// The split.
        split: Split,
        /// Pairs requested.
        requested: usize,
        /// Ordered pairings available.
        available: usize,
    },
}

/// Node angles (deg, clockwise from +12 deg, see the module docs) and the node of each station.
pub fn node_layout(nodes: usize, actuators: usize) -> Result<(Vec<f64>, Vec<usize>), BuiltinError> {
    if !(2..=sapo_core::M_MAX).contains(&actuators) {
        return Err(BuiltinError::Actuators(actuators));
    }
    let gaps = actuators - 1;
    let first = crate::data::ACTUATOR_FIRST_DEG;
    let lower_span = first - crate::data::ACTUATOR_LAST_DEG; // 204 deg
    let upper_span = 360.0 - lower_span; // 156 deg
                                         // At least two intervals on the upper arc; n = 2 nodes within the core's capacity.
    let (min, max) = (gaps + 2, sapo_core::N_MAX / 2);
    if nodes < min || nodes > max {
        return Err(BuiltinError::Nodes {
            nodes,
            min,
            max,
            actuators,
        });
    }
    // Intervals per station gap so that the spacing is as even as possible.
    let ideal = nodes as f64 * lower_span / 360.0 / gaps as f64;
    let q = (ideal.round() as usize).clamp(1, (nodes - 2) / gaps);
    let lower = gaps * q;
    let upper = nodes - lower;
    let mut angles = Vec::with_capacity(nodes);
    for k in 0..=lower {
        angles.push(first - lower_span * k as f64 / lower as f64);
    }
    for k in 1..upper {
        angles.push(first - lower_span - upper_span * k as f64 / upper as f64);
    }
    let stations = (0..actuators).map(|j| j * q).collect();
    Ok((angles, stations))
}

/// The assembled, factored ring model.
#[derive(Debug, Clone)]
pub struct RingModel {
    radius: f64,
    /// Centre of the cradle (rad).
    cradle_center: f64,
    /// Node angles (rad).
    theta: Vec<f64>,
    stations: Vec<usize>,
    /// Ring stiffness alone (singular: rigid-body modes).
    k_ring: DMatrix<f64>,
    /// Cholesky factor of ring + cradle.
    chol: Cholesky<f64, Dyn>,
}

fn positive(name: &'static str, value: f64) -> Result<(), BuiltinError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(BuiltinError::Parameter { name, value })
    }
}

fn non_negative(name: &'static str, value: f64) -> Result<(), BuiltinError> {
    if value.is_finite() && value >= 0.0 {
        Ok(())
    } else {
        Err(BuiltinError::Parameter { name, value })
    }
}

impl RingModel {
    /// Assembles and factors the stiffness for `cfg` (the shape parameters are not used here).
    pub fn new(cfg: &BuiltinConfig) -> Result<RingModel, BuiltinError> {
        positive("radius", cfg.radius)?;
        positive("section.youngs_modulus", cfg.section.youngs_modulus)?;
        positive("section.area", cfg.section.area)?;
        positive("section.inertia", cfg.section.inertia)?;
        positive("section.shear_stiffness", cfg.section.shear_stiffness)?;
        positive("cradle.width_deg", cfg.cradle.width_deg)?;
        non_negative("cradle.radial", cfg.cradle.radial)?;
        non_negative("cradle.tangential", cfg.cradle.tangential)?;
        if !cfg.cradle.center_deg.is_finite() {
            return Err(BuiltinError::Parameter {
                name: "cradle.center_deg",
                value: cfg.cradle.center_deg,
            });
        }
        let (angles, stations) = node_layout(cfg.nodes, cfg.actuators)?;
        let theta: Vec<f64> = angles.iter().map(|d| d.to_radians()).collect();
        let nn = theta.len();
        let r = cfg.radius;
        let pos: Vec<[f64; 2]> = theta.iter().map(|t| [r * t.cos(), r * t.sin()]).collect();
        let ea = cfg.section.youngs_modulus * cfg.section.area;
        let ei = cfg.section.youngs_modulus * cfg.section.inertia;
        let ga = cfg.section.shear_stiffness;

        let mut k_ring = DMatrix::<f64>::zeros(DOF * nn, DOF * nn);
        for e in 0..nn {
            let (a, b) = (e, (e + 1) % nn);
            let (dy, dz) = (pos[b][0] - pos[a][0], pos[b][1] - pos[a][1]);
            let len = (dy * dy + dz * dz).sqrt();
            let ke = frame_element(ea, ei, ga, len, dy / len, dz / len);
            let map = [
                DOF * a,
                DOF * a + 1,
                DOF * a + 2,
                DOF * b,
                DOF * b + 1,
                DOF * b + 2,
            ];
            for (p, &gp) in map.iter().enumerate() {
                for (q, &gq) in map.iter().enumerate() {
                    k_ring[(gp, gq)] += ke[p][q];
                }
            }
        }

        // Cradle springs with a Gaussian profile around the keel, lumped by tributary length.
        let mut k = k_ring.clone();
        let center = cfg.cradle.center_deg.to_radians();
        let width = cfg.cradle.width_deg.to_radians();
        for i in 0..nn {
            let d = wrap_angle(theta[i] - center) / width;
            if d.abs() > CRADLE_CUTOFF {
                continue;
            }
            let prev = wrap_angle(theta[(i + nn - 1) % nn] - theta[i]).abs();
            let next = wrap_angle(theta[(i + 1) % nn] - theta[i]).abs();
            let trib = r * 0.5 * (prev + next) * (-0.5 * d * d).exp();
            let (c, s) = (theta[i].cos(), theta[i].sin());
            let (nr, nt) = ([c, s], [-s, c]);
            for p in 0..2 {
                for q in 0..2 {
                    k[(DOF * i + p, DOF * i + q)] += trib
                        * (cfg.cradle.radial * nr[p] * nr[q]
                            + cfg.cradle.tangential * nt[p] * nt[q]);
                }
            }
        }
        let chol = Cholesky::new(k).ok_or(BuiltinError::Singular)?;
        Ok(RingModel {
            radius: r,
            cradle_center: center,
            theta,
            stations,
            k_ring,
            chol,
        })
    }

    /// Number of nodes.
    pub fn nodes(&self) -> usize {
        self.theta.len()
    }

    /// Node angles in degrees (convention in the module docs), strictly decreasing from +12
    /// (node 0) to just above -348 (the upper arc continues past -192 = +168 deg).
    pub fn node_angles_deg(&self) -> Vec<f64> {
        self.theta.iter().map(|t| t.to_degrees()).collect()
    }

    /// The node of each actuator station.
    pub fn station_nodes(&self) -> &[usize] {
        &self.stations
    }

    /// The nominal edge `(y_0, z_0, y_1, ...)`.
    pub fn nominal(&self) -> Vec<f64> {
        self.theta
            .iter()
            .flat_map(|t| [self.radius * t.cos(), self.radius * t.sin()])
            .collect()
    }

    /// Full nodal displacement `K^-1 f` (`f` has 3 entries per node: `f_y, f_z, moment`).
    fn solve(&self, f: DVector<f64>) -> DVector<f64> {
        self.chol.solve(&f)
    }

    /// Displacement of every DOF under a unit outward radial load at station `j`.
    fn station_response(&self, j: usize) -> DVector<f64> {
        let node = self.stations[j];
        let mut f = DVector::zeros(DOF * self.nodes());
        f[DOF * node] = self.theta[node].cos();
        f[DOF * node + 1] = self.theta[node].sin();
        self.solve(f)
    }

    /// `U = P K^-1 B` (column-major, in/lbf) with bounds `+-force_bound`.
    pub fn surrogate(&self, force_bound: f64) -> Surrogate {
        let nn = self.nodes();
        let m = self.stations.len();
        let mut u = Vec::with_capacity(2 * nn * m);
        for j in 0..m {
            let x = self.station_response(j);
            for i in 0..nn {
                u.push(x[DOF * i]);
                u.push(x[DOF * i + 1]);
            }
        }
        Surrogate {
            n: 2 * nn,
            m,
            u,
            lo: vec![-force_bound; m],
            hi: vec![force_bound; m],
        }
    }

    /// The radial-radial compliance block `C = B^T K^-1 B` (row-major m x m, in/lbf):
    /// `C[i m + j]` is the outward displacement of station `i` under a unit outward push at
    /// station `j`. Symmetric (Maxwell-Betti) and positive definite.
    pub fn radial_compliance(&self) -> Vec<f64> {
        let m = self.stations.len();
        let mut c = vec![0.0; m * m];
        for j in 0..m {
            let x = self.station_response(j);
            for (i, &node) in self.stations.iter().enumerate() {
                let t = self.theta[node];
                c[i * m + j] = x[DOF * node] * t.cos() + x[DOF * node + 1] * t.sin();
            }
        }
        c
    }

    /// Response `(dy, dz)` per node to distributed radial `p` and tangential `q` line loads
    /// (lbf/in, per node), lumped by tributary length, acting on the arc of `arc_deg` centred on
    /// the cradle.
    pub fn load_response(&self, p: &[f64], q: &[f64], arc_deg: f64) -> Vec<f64> {
        let nn = self.nodes();
        let mut f = DVector::zeros(DOF * nn);
        let half = 0.5 * arc_deg.to_radians();
        for i in 0..nn {
            if wrap_angle(self.theta[i] - self.cradle_center).abs() > half + 1e-9 {
                continue;
            }
            let prev = wrap_angle(self.theta[(i + nn - 1) % nn] - self.theta[i]).abs();
            let next = wrap_angle(self.theta[(i + 1) % nn] - self.theta[i]).abs();
            let trib = self.radius * 0.5 * (prev + next);
            let (c, s) = (self.theta[i].cos(), self.theta[i].sin());
            f[DOF * i] = trib * (p[i] * c - q[i] * s);
            f[DOF * i + 1] = trib * (p[i] * s + q[i] * c);
        }
        let x = self.solve(f);
        (0..nn).flat_map(|i| [x[DOF * i], x[DOF * i + 1]]).collect()
    }

    /// The measured deviation of a stress-free edge `(w, v, w')` (radial, tangential, and
    /// `dw/dtheta` per node) seated in the cradle: `K^-1 K_ring d0`, returned as `(dy, dz)`
    /// per node, interleaved.
    pub fn seat(&self, w: &[f64], v: &[f64], dw: &[f64]) -> Vec<f64> {
        let nn = self.nodes();
        let mut d0 = DVector::zeros(DOF * nn);
        for i in 0..nn {
            let (c, s) = (self.theta[i].cos(), self.theta[i].sin());
            d0[DOF * i] = w[i] * c - v[i] * s;
            d0[DOF * i + 1] = w[i] * s + v[i] * c;
            // Rotation of the tangent of the deviated edge (counter-clockwise positive).
            d0[DOF * i + 2] = (v[i] - dw[i]) / self.radius;
        }
        let x = self.solve(&self.k_ring * d0);
        (0..nn).flat_map(|i| [x[DOF * i], x[DOF * i + 1]]).collect()
    }
}

/// Wraps an angle difference to `(-pi, pi]`.
fn wrap_angle(a: f64) -> f64 {
    let t = a.rem_euclid(2.0 * PI);
    if t > PI {
        t - 2.0 * PI
    } else {
        t
    }
}

/// Global stiffness of a straight 2D Timoshenko frame element of length `len` and direction
/// `(c, s)`, DOFs `(u_y, u_z, phi)` at both ends: `T^T k_local T`. `phi_s = 12 EI / (GA_s L^2)`
/// is the shear-flexibility ratio (0 = Euler-Bernoulli).
fn frame_element(ea: f64, ei: f64, ga: f64, len: f64, c: f64, s: f64) -> [[f64; 6]; 6] {
    let phi = 12.0 * ei / (ga * len * len);
    let d = 1.0 + phi;
    let a = ea / len;
    let b1 = 12.0 * ei / (d * len.powi(3));
    let b2 = 6.0 * ei / (d * len * len);
    let b3 = (4.0 + phi) * ei / (d * len);
    let b4 = (2.0 - phi) * ei / (d * len);
    let kl = [
        [a, 0.0, 0.0, -a, 0.0, 0.0],
        [0.0, b1, b2, 0.0, -b1, b2],
        [0.0, b2, b3, 0.0, -b2, b4],
        [-a, 0.0, 0.0, a, 0.0, 0.0],
        [0.0, -b1, -b2, 0.0, b1, -b2],
        [0.0, b2, b4, 0.0, -b2, b3],
    ];
    // Local (axial, transverse, phi) = T global (y, z, phi).
    let mut t = [[0.0; 6]; 6];
    for o in [0, 3] {
        t[o][o] = c;
        t[o][o + 1] = s;
        t[o + 1][o] = -s;
        t[o + 1][o + 1] = c;
        t[o + 2][o + 2] = 1.0;
    }
    let mut out = [[0.0; 6]; 6];
    for p in 0..6 {
        for q in 0..6 {
            let mut acc = 0.0;
            for x in 0..6 {
                if t[x][p] == 0.0 {
                    continue;
                }
                for y in 0..6 {
                    acc += t[x][p] * kl[x][y] * t[y][q];
                }
            }
            out[p][q] = acc;
        }
    }
    out
}

/// Draws one incoming shape (coordinates, interleaved) from the shape model.
fn draw_shape(
    model: &RingModel,
    sm: &ShapeModel,
    nominal: &[f64],
    rng: &mut ChaCha8Rng,
) -> Vec<f64> {
    let nn = model.nodes();
    let scale = (sm.amplitude_spread * rng.sample::<f64, _>(StandardNormal)).exp();
    // Ovalisation: the equivalent distributed load (radial p, tangential q, lbf/in).
    let (mut p, mut q) = (vec![0.0; nn], vec![0.0; nn]);
    for k in sm.k_min..=sm.k_max {
        let kf = f64::from(k);
        let rms = scale * sm.mode_rms * (kf / f64::from(sm.k_min)).powf(-sm.mode_decay);
        let c: [f64; 4] = std::array::from_fn(|_| rms * rng.sample::<f64, _>(StandardNormal));
        for i in 0..nn {
            let (ck, sk) = ((kf * model.theta[i]).cos(), (kf * model.theta[i]).sin());
            p[i] += c[0] * ck + c[1] * sk;
            q[i] += sm.tangential_ratio * (c[2] * ck + c[3] * sk);
        }
    }
    let mut dev = model.load_response(&p, &q, sm.load_arc_deg);
    // Waviness: stress-free geometric bumps, seated in the cradle.
    let (mut w, v, mut dw) = (vec![0.0; nn], vec![0.0; nn], vec![0.0; nn]);
    let width = sm.bump_width_deg.to_radians();
    for _ in 0..sm.bumps {
        let center = rng.gen_range(-PI..PI);
        let c = scale * sm.bump_rms * rng.sample::<f64, _>(StandardNormal);
        for i in 0..nn {
            let d = wrap_angle(model.theta[i] - center) / width;
            let g = c * (-0.5 * d * d).exp();
            w[i] += g;
            dw[i] += -g * d / width;
        }
    }
    if sm.bumps > 0 {
        for (d, s) in dev.iter_mut().zip(model.seat(&w, &v, &dw)) {
            *d += s;
        }
    }
    nominal
        .iter()
        .zip(dev)
        .map(|(p, d)| p + d + sm.noise_std * rng.sample::<f64, _>(StandardNormal))
        .collect()
}

/// `count` distinct ordered pairs `(source, target)` of distinct indices in `0..len`.
fn draw_pairs(
    len: usize,
    count: usize,
    split: Split,
    rng: &mut ChaCha8Rng,
) -> Result<Vec<(usize, usize)>, BuiltinError> {
    let mut all: Vec<(usize, usize)> = (0..len)
        .flat_map(|s| (0..len).filter(move |&t| t != s).map(move |t| (s, t)))
        .collect();
    if count > all.len() {
        return Err(BuiltinError::TooManyPairs {
            split,
            requested: count,
            available: all.len(),
        });
    }
    let (chosen, _) = all.partial_shuffle(rng, count);
    Ok(chosen.to_vec())
}

fn check_shape_model(sm: &ShapeModel) -> Result<(), BuiltinError> {
    non_negative("shapes.mode_rms", sm.mode_rms)?;
    non_negative("shapes.mode_decay", sm.mode_decay)?;
    non_negative("shapes.amplitude_spread", sm.amplitude_spread)?;
    non_negative("shapes.bump_rms", sm.bump_rms)?;
    non_negative("shapes.tangential_ratio", sm.tangential_ratio)?;
    positive("shapes.load_arc_deg", sm.load_arc_deg)?;
    positive("shapes.bump_width_deg", sm.bump_width_deg)?;
    non_negative("shapes.noise_std", sm.noise_std)?;
    if sm.k_min == 0 || sm.k_max < sm.k_min {
        return Err(BuiltinError::Parameter {
            name: "shapes.k_min..k_max",
            value: f64::from(sm.k_min),
        });
    }
    Ok(())
}

/// Builds the built-in instance: the surrogate of the ring model, `n_train_shapes +
/// n_test_shapes` shapes named `B000..` (train first) and the pairs, all from `cfg.seed`.
pub fn instance(cfg: &BuiltinConfig) -> Result<Instance, BuiltinError> {
    check_shape_model(&cfg.shapes)?;
    positive("force_bound", cfg.force_bound)?;
    let model = RingModel::new(cfg)?;
    let surrogate = model.surrogate(cfg.force_bound);
    let nominal = model.nominal();
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let total = cfg.n_train_shapes + cfg.n_test_shapes;
    let shapes: Vec<Shape> = (0..total)
        .map(|i| Shape {
            name: format!("B{i:03}"),
            split: if i < cfg.n_train_shapes {
                Split::Train
            } else {
                Split::Test
            },
            coords: draw_shape(&model, &cfg.shapes, &nominal, &mut rng),
        })
        .collect();
    let mut pairs = Vec::with_capacity(cfg.n_train_pairs + cfg.n_test_pairs);
    for (split, count) in [
        (Split::Train, cfg.n_train_pairs),
        (Split::Test, cfg.n_test_pairs),
    ] {
        let members: Vec<&Shape> = shapes.iter().filter(|s| s.split == split).collect();
        for (s, t) in draw_pairs(members.len(), count, split, &mut rng)? {
            pairs.push(Pair::from_shapes(members[s], members[t], split));
        }
    }
    Ok(Instance {
        source: Source::Builtin { seed: cfg.seed },
        surrogate,
        shapes,
        pairs,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_layout_mirrors_the_real_set() -> Result<(), BuiltinError> {
        let (angles, stations) = node_layout(177, 18)?;
        assert_eq!(angles.len(), 177);
        assert_eq!(stations[1], 6);
        assert_eq!(stations[17], 102);
        for (j, &s) in stations.iter().enumerate() {
            assert!((angles[s] - (12.0 - 12.0 * j as f64)).abs() < 1e-9);
        }
        // 2 deg on the lower arc, 156/75 deg on the upper arc, strictly decreasing.
        assert!((angles[0] - angles[1] - 2.0).abs() < 1e-9);
        assert!((angles[103] - angles[104] - 156.0 / 75.0).abs() < 1e-9);
        assert!(angles.windows(2).all(|w| w[0] > w[1]));
        assert!((angles[176] - (-348.0 + 156.0 / 75.0)).abs() < 1e-9);
        Ok(())
    }

    #[test]
    fn rejects_bad_layouts() {
        assert!(matches!(
            node_layout(10, 18),
            Err(BuiltinError::Nodes { .. })
        ));
        assert!(matches!(
            node_layout(300, 18),
            Err(BuiltinError::Nodes { .. })
        ));
        assert!(matches!(
            node_layout(177, 19),
            Err(BuiltinError::Actuators(19))
        ));
    }

    #[test]
    fn element_is_symmetric_with_rigid_modes() {
        let k = frame_element(1e8, 2e8, 1e6, 3.8, 0.6, 0.8);
        for p in 0..6 {
            for q in 0..6 {
                assert!((k[p][q] - k[q][p]).abs() <= 1e-9 * k[p][p].abs().max(1.0));
            }
        }
        // A rigid translation (1, 2) and a rigid rotation about node a produce no force.
        let trans = [1.0, 2.0, 0.0, 1.0, 2.0, 0.0];
        let rot = [0.0, 0.0, 1.0, -0.8 * 3.8, 0.6 * 3.8, 1.0];
        for mode in [trans, rot] {
            for row in &k {
                let f: f64 = row.iter().zip(&mode).map(|(a, b)| a * b).sum();
                assert!(f.abs() < 1e-6 * 1e8, "{f}");
            }
        }
    }
}
