//! Figures 9 and 13: the fuselage edge cross-section (the `y`-`z` plane) of one pair before and
//! after shape control, one panel per method, each with three views:
//!
//! 1. the section itself: the nominal edge (grey), the gap before control drawn around it
//!    (`nominal + k psi`, red dashed) and after control (`nominal + k delta`, blue) with the
//!    deviations exaggerated by a factor `k` (the same for both, so the after curve shows how
//!    much of the gap is closed), the candidate actuator stations (hollow), the chosen ones
//!    (filled, numbered) and one arrow per force;
//! 2. the forces per actuator (lbf) as bars, with the force bounds dashed;
//! 3. the largest gap component `max(|dy_i|, |dz_i|)` per node against the node angle
//!    (log scale), before and after, with the MG after as a dashed line.
//!
//! `delta = psi + U F` is recomputed from the surrogate and the forces, and checked against
//! the MG the evaluation reported (a mismatch means the evaluation used another surrogate).
//!
//! **Force arrows, an assumption:** each actuator is taken to act along the radial line through
//! its station on the nominal circle (the data set gives no line of action; the actuators of
//! the source environment push or pull the skin radially). The arrow's sense is the sense in
//! which the force moves the edge at the actuator's own station: `sign(F_j) * sign(u_jj . r_j)`
//! with `u_jj` the displacement per lbf of column `j` of `U` at the node nearest the station
//! and `r_j` the outward radial unit vector. For a linear elastic structure the displacement at
//! the loaded point has a positive component along the load, so this is the direction of the
//! force itself. In both the real data set and the built-in model every column gives +1, i.e.
//! a positive force pushes the edge outward (checked in `host/tests/plot_section.rs`). Arrow lengths are proportional to `|F_j|`, the largest force of the figure
//! drawn at 16 % of the radius. Angles follow the data set's convention, `atan2(z, y)`, shown
//! in (-270, 90] degrees so that the actuators' lower arc (+12 to -192 degrees) is contiguous.

use super::{
    colour, fmt_tick, write_figure, CategoryAxis, DrawResult, EvalPair, Figure, LogAxis, PlotError,
    Written, FONT,
};
use crate::{Metrics, Pair, Surrogate};
use plotters::coord::Shift;
use plotters::element::DashedPathElement;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::path::Path;

/// Colour of the gap before control.
const BEFORE: RGBColor = RGBColor(214, 39, 40);
/// Colour of the gap after control.
const AFTER: RGBColor = RGBColor(31, 119, 180);
/// Colour of the nominal edge and the unused stations.
const NOMINAL: RGBColor = RGBColor(150, 150, 150);
/// Colour of forces (arrows and bars).
const FORCE: RGBColor = RGBColor(44, 160, 44);
/// Longest force arrow, as a fraction of the radius.
const ARROW_FRACTION: f64 = 0.16;
/// Target largest exaggerated deviation before control, as a fraction of the radius.
const DEVIATION_FRACTION: f64 = 0.2;
/// Floor of the per-node gap on the log axis (inches).
const GAP_FLOOR: f64 = 1e-7;

/// Where the nodes and the actuator stations of the edge are.
#[derive(Clone, Debug, PartialEq)]
pub struct SectionGeometry {
    /// Nominal `(y, z)` of each node (inches), in the node order of `psi`.
    pub nominal: Vec<[f64; 2]>,
    /// `(y, z)` of each candidate actuator station (inches), in actuator order.
    pub stations: Vec<[f64; 2]>,
}

impl SectionGeometry {
    /// The real data set's geometry: the nominal shape `shapes/SolutionInputUndeformed.npy` and
    /// the stations at `linspace(12, -192, 18)` degrees on the circle of radius 108 in.
    pub fn lutz(dir: &Path) -> Result<SectionGeometry, crate::data::DataError> {
        let shape = crate::data::load_undeformed(dir)?;
        Ok(SectionGeometry {
            nominal: shape.coords.chunks_exact(2).map(|c| [c[0], c[1]]).collect(),
            stations: crate::data::actuator_coords(crate::data::RADIUS),
        })
    }

    /// The built-in model's geometry: its nominal circle (nodes in the model's order) and the
    /// stations at their nodes.
    pub fn builtin(
        cfg: &crate::builtin::BuiltinConfig,
    ) -> Result<SectionGeometry, crate::builtin::BuiltinError> {
        let model = crate::builtin::RingModel::new(cfg)?;
        let nominal: Vec<[f64; 2]> = model
            .nominal()
            .chunks_exact(2)
            .map(|c| [c[0], c[1]])
            .collect();
        let stations = model
            .station_nodes()
            .iter()
            .filter_map(|&i| nominal.get(i).copied())
            .collect();
        Ok(SectionGeometry { nominal, stations })
    }

    /// An ideal circle of `nodes` nodes at angles `first_deg + i 360/nodes` (the order of
    /// `psi`) with stations at the given angles, all on radius `radius`.
    pub fn circle(
        nodes: usize,
        radius: f64,
        first_deg: f64,
        station_deg: &[f64],
    ) -> SectionGeometry {
        let at = |d: f64| {
            let t = d.to_radians();
            [radius * t.cos(), radius * t.sin()]
        };
        SectionGeometry {
            nominal: (0..nodes)
                .map(|i| at(first_deg + 360.0 * i as f64 / nodes as f64))
                .collect(),
            stations: station_deg.iter().map(|&d| at(d)).collect(),
        }
    }

    /// Mean distance of the nominal nodes from the origin (inches).
    pub fn radius(&self) -> f64 {
        if self.nominal.is_empty() {
            return 1.0;
        }
        self.nominal.iter().map(|p| p[0].hypot(p[1])).sum::<f64>() / self.nominal.len() as f64
    }

    /// The node nearest to station `j`.
    pub fn station_node(&self, j: usize) -> Option<usize> {
        let s = self.stations.get(j)?;
        let d2 = |p: &[f64; 2]| (p[0] - s[0]).powi(2) + (p[1] - s[1]).powi(2);
        (0..self.nominal.len())
            .min_by(|&a, &b| d2(&self.nominal[a]).total_cmp(&d2(&self.nominal[b])))
    }

    /// Outward radial unit vector at station `j` (`[0, 0]` for a station at the origin).
    pub fn radial(&self, j: usize) -> [f64; 2] {
        let Some(s) = self.stations.get(j) else {
            return [0.0, 0.0];
        };
        let r = s[0].hypot(s[1]);
        if r > 0.0 {
            [s[0] / r, s[1] / r]
        } else {
            [0.0, 0.0]
        }
    }
}

/// Display angle of a point: `atan2(z, y)` in degrees, in (-270, 90].
pub fn display_angle(p: [f64; 2]) -> f64 {
    let a = p[1].atan2(p[0]).to_degrees();
    if a > 90.0 {
        a - 360.0
    } else {
        a
    }
}

/// One method's plan for the pair.
#[derive(Clone, Debug, PartialEq)]
pub struct SectionMethod {
    /// Panel label, e.g. `SAPO-RL`.
    pub label: String,
    /// Chosen actuators.
    pub actuators: Vec<usize>,
    /// Their forces (lbf), same order.
    pub forces: Vec<f64>,
    /// The MG the evaluation reported, checked against the recomputed one.
    pub reported_mg: Option<f64>,
}

impl SectionMethod {
    /// From one pair of an evaluation file.
    pub fn from_eval(label: &str, p: &EvalPair) -> SectionMethod {
        SectionMethod {
            label: label.to_string(),
            actuators: p.actuators.clone(),
            forces: p.forces.clone(),
            reported_mg: Some(p.mg),
        }
    }
}

/// Relative tolerance between the reported and the recomputed MG (the f32 controller agrees
/// with the host to 1e-4).
const MG_TOLERANCE: f64 = 1e-3;

/// Figure 9/13 for one pair.
#[derive(Clone, Debug, PartialEq)]
pub struct SectionFigure {
    /// Node and station positions.
    pub geometry: SectionGeometry,
    /// The surrogate the forces act through.
    pub surrogate: Surrogate,
    /// The pair (its `psi`).
    pub pair: Pair,
    /// One panel each.
    pub methods: Vec<SectionMethod>,
    /// Deviation exaggeration factor; `None` picks a round factor that draws the largest node
    /// deviation before control at about 20 % of the radius.
    pub exaggeration: Option<f64>,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
}

impl SectionFigure {
    /// The figure with an automatic factor, 600 px wide per panel (at least 800), 1000 px tall.
    pub fn new(
        geometry: SectionGeometry,
        surrogate: Surrogate,
        pair: Pair,
        methods: Vec<SectionMethod>,
    ) -> SectionFigure {
        let width = (600 * methods.len().max(1) as u32).clamp(800, 3000);
        SectionFigure {
            geometry,
            surrogate,
            pair,
            methods,
            exaggeration: None,
            width,
            height: 1000,
        }
    }

    /// Checks sizes, indices, force bounds and the reported MGs.
    pub fn validate(&self) -> Result<(), PlotError> {
        let s = &self.surrogate;
        let g = &self.geometry;
        let bad = |m: String| Err(PlotError::Input(m));
        if self.methods.is_empty() {
            return bad("no method to plot".into());
        }
        if self.pair.psi.len() != s.n || s.n != 2 * g.nominal.len() {
            return bad(format!(
                "pair {}: psi has {} components, the surrogate {} and the geometry {} nodes",
                self.pair.name,
                self.pair.psi.len(),
                s.n,
                g.nominal.len()
            ));
        }
        if g.stations.len() != s.m {
            return bad(format!(
                "{} actuator stations for {} surrogate columns",
                g.stations.len(),
                s.m
            ));
        }
        if let Some(k) = self.exaggeration.filter(|k| !k.is_finite() || *k <= 0.0) {
            return bad(format!("exaggeration factor {k} is not positive"));
        }
        for meth in &self.methods {
            let name = &meth.label;
            if meth.forces.len() != meth.actuators.len() {
                return bad(format!(
                    "{name}: {} forces for {} actuators (the evaluation file must record forces)",
                    meth.forces.len(),
                    meth.actuators.len()
                ));
            }
            for (k, (&j, &f)) in meth.actuators.iter().zip(&meth.forces).enumerate() {
                if j >= s.m {
                    return bad(format!("{name}: actuator {j} does not exist (m = {})", s.m));
                }
                if meth.actuators[..k].contains(&j) {
                    return bad(format!("{name}: actuator {j} is chosen twice"));
                }
                let slack = 1e-6 * (s.hi[j].abs().max(s.lo[j].abs()).max(1.0));
                if !f.is_finite() || f < s.lo[j] - slack || f > s.hi[j] + slack {
                    return bad(format!(
                        "{name}: force {f} lbf on actuator {j} is outside [{}, {}]",
                        s.lo[j], s.hi[j]
                    ));
                }
            }
            if let Some(r) = meth.reported_mg {
                let mg = Metrics::of(&self.after(meth)).mg;
                if (mg - r).abs() > MG_TOLERANCE * r.abs().max(mg.abs()) + 1e-9 {
                    return bad(format!(
                        "{name}: the evaluation reports MG {r} on pair {} but its forces give {mg} \
                         with this surrogate (was it evaluated on another data set?)",
                        self.pair.name
                    ));
                }
            }
        }
        Ok(())
    }

    /// The full force vector (length m) of a method.
    pub fn full_forces(&self, meth: &SectionMethod) -> Vec<f64> {
        let mut f = vec![0.0; self.surrogate.m];
        for (&j, &v) in meth.actuators.iter().zip(&meth.forces) {
            if let Some(slot) = f.get_mut(j) {
                *slot = v;
            }
        }
        f
    }

    /// `delta = psi + U F` of a method.
    pub fn after(&self, meth: &SectionMethod) -> Vec<f64> {
        self.surrogate
            .apply(&self.pair.psi, &self.full_forces(meth))
    }

    /// The exaggeration factor in use.
    pub fn factor(&self) -> f64 {
        if let Some(k) = self.exaggeration {
            return k;
        }
        let dev = self
            .pair
            .psi
            .chunks_exact(2)
            .map(|c| c[0].hypot(c[1]))
            .fold(0.0f64, f64::max);
        if dev <= 0.0 {
            return 1.0;
        }
        nice_floor(DEVIATION_FRACTION * self.geometry.radius() / dev)
    }

    /// The sense (+1 or -1) in which a positive force on actuator `j` moves its own station
    /// outward (see the module docs); +1 when `U` gives no radial motion there.
    pub fn outward_sense(&self, j: usize) -> f64 {
        let Some(i) = self.geometry.station_node(j) else {
            return 1.0;
        };
        if j >= self.surrogate.m {
            return 1.0;
        }
        let col = self.surrogate.column(j);
        let r = self.geometry.radial(j);
        let ur = col[2 * i] * r[0] + col[2 * i + 1] * r[1];
        if ur < 0.0 {
            -1.0
        } else {
            1.0
        }
    }
}

/// The largest of 1, 2, 5 times a power of ten that is <= x (x > 0); values below 1 stay
/// one significant digit.
fn nice_floor(x: f64) -> f64 {
    let p = 10f64.powf(x.log10().floor());
    let m = x / p;
    let f = if m >= 5.0 {
        5.0
    } else if m >= 2.0 {
        2.0
    } else {
        1.0
    };
    f * p
}

/// Draws the figure and writes `PREFIX.png` and `PREFIX.svg`.
pub fn plot_section(fig: &SectionFigure, prefix: &Path) -> Result<Written, PlotError> {
    fig.validate()?;
    write_figure(fig, prefix)
}

/// Node positions `nominal + k d` in angular order, closed.
fn loop_of(nominal: &[[f64; 2]], d: &[f64], k: f64) -> Vec<(f64, f64)> {
    let mut order: Vec<usize> = (0..nominal.len()).collect();
    order.sort_by(|&a, &b| display_angle(nominal[a]).total_cmp(&display_angle(nominal[b])));
    let mut pts: Vec<(f64, f64)> = order
        .iter()
        .map(|&i| {
            (
                nominal[i][0] + k * d[2 * i],
                nominal[i][1] + k * d[2 * i + 1],
            )
        })
        .collect();
    if let Some(&first) = pts.first() {
        pts.push(first);
    }
    pts
}

/// Per-node largest gap component, as `(display angle, gap)` sorted by angle.
fn node_gaps(nominal: &[[f64; 2]], d: &[f64]) -> Vec<(f64, f64)> {
    let mut pts: Vec<(f64, f64)> = nominal
        .iter()
        .enumerate()
        .map(|(i, &p)| {
            (
                display_angle(p),
                d[2 * i].abs().max(d[2 * i + 1].abs()).max(GAP_FLOOR),
            )
        })
        .collect();
    pts.sort_by(|a, b| a.0.total_cmp(&b.0));
    pts
}

/// Margins and label areas of the cross-section chart (pixels), used to give it equal axes.
const MARGIN: u32 = 12;
const X_LABELS: u32 = 40;
const Y_LABELS: u32 = 60;

impl Figure for SectionFigure {
    fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        let k = self.factor();
        let title = format!(
            "Pair {}: edge before and after shape control (deviations x{})",
            self.pair.name,
            fmt_tick(k)
        );
        let root = root.titled(&title, (FONT, 20))?;
        let f_max = self
            .methods
            .iter()
            .flat_map(|m| m.forces.iter().map(|f| f.abs()))
            .fold(0.0f64, f64::max);
        let panels = root.split_evenly((1, self.methods.len().max(1)));
        for (i, (area, meth)) in panels.iter().zip(&self.methods).enumerate() {
            self.draw_panel(area, meth, k, f_max, i)?;
        }
        Ok(())
    }
}

impl SectionFigure {
    fn draw_panel<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
        meth: &SectionMethod,
        k: f64,
        f_max: f64,
        index: usize,
    ) -> DrawResult<DB> {
        let delta = self.after(meth);
        let after = Metrics::of(&delta);
        let before = Metrics::of(&self.pair.psi);
        let caption = format!(
            "{}: {} actuators, MG {} -> {} in",
            meth.label,
            meth.actuators.len(),
            fmt_tick(before.mg),
            fmt_tick(after.mg)
        );
        let area = area.titled(&caption, (FONT, 17))?;
        let h = area.dim_in_pixel().1;
        let (top, rest) = area.split_vertically((h as f64 * 0.6) as u32);
        let h2 = rest.dim_in_pixel().1;
        let (mid, bottom) = rest.split_vertically(h2 / 2);
        self.draw_cross_section(&top, meth, &delta, k, f_max)?;
        self.draw_forces(&mid, meth, index)?;
        self.draw_node_gaps(&bottom, meth, &delta, after.mg)
    }

    fn draw_cross_section<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
        meth: &SectionMethod,
        delta: &[f64],
        k: f64,
        f_max: f64,
    ) -> DrawResult<DB> {
        let g = &self.geometry;
        let radius = g.radius();
        let nominal = loop_of(&g.nominal, &vec![0.0; self.pair.psi.len()], 0.0);
        let before = loop_of(&g.nominal, &self.pair.psi, k);
        let after = loop_of(&g.nominal, delta, k);
        let arrow_len = ARROW_FRACTION * radius;
        let mut arrows = Vec::new();
        for (&j, &f) in meth.actuators.iter().zip(&meth.forces) {
            if f_max <= 0.0 || f == 0.0 {
                continue;
            }
            let r = g.radial(j);
            let s = g.stations[j];
            let len = arrow_len * f.abs() / f_max * f.signum() * self.outward_sense(j);
            arrows.push((s, [s[0] + len * r[0], s[1] + len * r[1]]));
        }
        // Labels sit outside everything else, on each chosen station's radial line.
        let outer = before
            .iter()
            .chain(&after)
            .map(|p| p.0.hypot(p.1))
            .fold(radius, f64::max)
            .max(radius + arrow_len);
        let label_r = outer + 0.07 * radius;

        // Equal scales on both axes: fit the data box to the plotting area's aspect ratio.
        let (w, h) = area.dim_in_pixel();
        let pw = f64::from(w.saturating_sub(2 * MARGIN + Y_LABELS).max(10));
        let ph = f64::from(h.saturating_sub(2 * MARGIN + X_LABELS).max(10));
        let mut lo = [f64::INFINITY; 2];
        let mut hi = [f64::NEG_INFINITY; 2];
        for p in before.iter().chain(&after).chain(&nominal) {
            lo = [lo[0].min(p.0), lo[1].min(p.1)];
            hi = [hi[0].max(p.0), hi[1].max(p.1)];
        }
        lo = [lo[0].min(-label_r), lo[1].min(-label_r)];
        hi = [hi[0].max(label_r), hi[1].max(label_r)];
        let pad = 0.05 * radius;
        let (sx, sy) = (hi[0] - lo[0] + 2.0 * pad, hi[1] - lo[1] + 2.0 * pad);
        let scale = (sx / pw).max(sy / ph);
        let (cx, cy) = ((lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0);
        let (hx, hy) = (scale * pw / 2.0, scale * ph / 2.0);

        let mut chart = ChartBuilder::on(area)
            .margin(MARGIN)
            .x_label_area_size(X_LABELS)
            .y_label_area_size(Y_LABELS)
            .build_cartesian_2d(cx - hx..cx + hx, cy - hy..cy + hy)?;
        chart
            .configure_mesh()
            .x_desc("y (in)")
            .y_desc("z (in)")
            .x_label_formatter(&|v| fmt_tick(*v))
            .y_label_formatter(&|v| fmt_tick(*v))
            .label_style((FONT, 12))
            .axis_desc_style((FONT, 14))
            .light_line_style(RGBColor(245, 245, 245))
            .bold_line_style(RGBColor(225, 225, 225))
            .draw()?;
        chart
            .draw_series(LineSeries::new(nominal, NOMINAL.stroke_width(1)))?
            .label("nominal edge")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], NOMINAL.stroke_width(1)));
        // After first, so that the dashed before curve stays visible where the two coincide.
        chart
            .draw_series(LineSeries::new(after, AFTER.stroke_width(2)))?
            .label(format!("after (x{})", fmt_tick(k)))
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], AFTER.stroke_width(2)));
        chart
            .draw_series(DashedLineSeries::new(before, 8, 4, BEFORE.stroke_width(2)))?
            .label(format!("before (x{})", fmt_tick(k)))
            .legend(|(x, y)| {
                DashedPathElement::new(vec![(x, y), (x + 24, y)], 6, 3, BEFORE.stroke_width(2))
            });
        let unused: Vec<(f64, f64)> = (0..g.stations.len())
            .filter(|j| !meth.actuators.contains(j))
            .map(|j| (g.stations[j][0], g.stations[j][1]))
            .collect();
        chart
            .draw_series(
                unused
                    .into_iter()
                    .map(|p| Circle::new(p, 4, NOMINAL.stroke_width(1))),
            )?
            .label("unused station")
            .legend(|(x, y)| Circle::new((x + 12, y), 4, NOMINAL.stroke_width(1)));
        chart
            .draw_series(
                meth.actuators
                    .iter()
                    .map(|&j| Circle::new((g.stations[j][0], g.stations[j][1]), 5, BLACK.filled())),
            )?
            .label("chosen actuator")
            .legend(|(x, y)| Circle::new((x + 12, y), 5, BLACK.filled()));
        let mut arrow_elems: Vec<DynElement<'static, DB, (f64, f64)>> = Vec::new();
        let head = 0.035 * radius;
        for (a, b) in &arrows {
            let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
            let len = dx.hypot(dy);
            arrow_elems.push(
                PathElement::new(vec![(a[0], a[1]), (b[0], b[1])], FORCE.stroke_width(2))
                    .into_dyn(),
            );
            if len > 0.0 {
                let (ux, uy) = (dx / len, dy / len);
                let hl = head.min(0.6 * len);
                for side in [-1.0, 1.0] {
                    // Two barbs at +-30 degrees off the shaft.
                    let (c, s) = (30f64.to_radians().cos(), side * 30f64.to_radians().sin());
                    let (bx, by) = (-(ux * c - uy * s), -(ux * s + uy * c));
                    arrow_elems.push(
                        PathElement::new(
                            vec![(b[0], b[1]), (b[0] + hl * bx, b[1] + hl * by)],
                            FORCE.stroke_width(2),
                        )
                        .into_dyn(),
                    );
                }
            }
        }
        chart
            .draw_series(arrow_elems)?
            .label("force (length ~ |F|)")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], FORCE.stroke_width(2)));
        let label_style =
            TextStyle::from((FONT, 12).into_font()).pos(Pos::new(HPos::Center, VPos::Center));
        chart.draw_series(meth.actuators.iter().map(|&j| {
            let r = g.radial(j);
            Text::new(
                j.to_string(),
                (label_r * r[0], label_r * r[1]),
                label_style.clone(),
            )
        }))?;
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(160, 160, 160))
            .label_font((FONT, 12))
            .draw()
    }

    fn draw_forces<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
        meth: &SectionMethod,
        index: usize,
    ) -> DrawResult<DB> {
        let s = &self.surrogate;
        let f = self.full_forces(meth);
        let bound =
            s.lo.iter()
                .chain(&s.hi)
                .map(|b| b.abs())
                .filter(|b| b.is_finite())
                .fold(0.0f64, f64::max);
        let f_abs = f.iter().map(|v| v.abs()).fold(0.0f64, f64::max);
        let top = if bound > 0.0 { bound } else { f_abs.max(1.0) } * 1.08;
        let mut chart = ChartBuilder::on(area)
            .margin(MARGIN)
            .caption("Forces per actuator", (FONT, 14))
            .x_label_area_size(36)
            .y_label_area_size(Y_LABELS)
            .build_cartesian_2d(CategoryAxis { groups: s.m }, -top..top)?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_desc("actuator")
            .y_desc("force (lbf)")
            .y_labels(5)
            .x_label_formatter(&|v| format!("{}", v.round() as i64))
            .y_label_formatter(&|v| fmt_tick(*v))
            .label_style((FONT, 12))
            .axis_desc_style((FONT, 14))
            .light_line_style(RGBColor(245, 245, 245))
            .bold_line_style(RGBColor(225, 225, 225))
            .draw()?;
        let c = if self.methods.len() > 1 {
            colour(index)
        } else {
            FORCE
        };
        chart.draw_series(meth.actuators.iter().zip(&meth.forces).map(|(&j, &v)| {
            Rectangle::new(
                [(j as f64 - 0.32, 0.0), (j as f64 + 0.32, v)],
                c.mix(0.8).filled(),
            )
        }))?;
        let x = (-0.5, s.m as f64 - 0.5);
        chart.draw_series([PathElement::new(
            vec![(x.0, 0.0), (x.1, 0.0)],
            BLACK.stroke_width(1),
        )])?;
        if bound > 0.0 {
            for b in [
                s.hi.iter().fold(f64::NEG_INFINITY, |a, &v| a.max(v)),
                s.lo.iter().fold(f64::INFINITY, |a, &v| a.min(v)),
            ] {
                if b.is_finite() {
                    chart.draw_series(DashedLineSeries::new(
                        [(x.0, b), (x.1, b)],
                        6,
                        4,
                        NOMINAL.stroke_width(1),
                    ))?;
                }
            }
        }
        Ok(())
    }

    fn draw_node_gaps<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
        meth: &SectionMethod,
        delta: &[f64],
        mg_after: f64,
    ) -> DrawResult<DB> {
        let g = &self.geometry;
        let before = node_gaps(&g.nominal, &self.pair.psi);
        let after = node_gaps(&g.nominal, delta);
        let (ylo, yhi) = before
            .iter()
            .chain(&after)
            .map(|p| p.1)
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
                (a.min(v), b.max(v))
            });
        let (ylo, yhi) = if ylo.is_finite() {
            (ylo / 2.0, yhi * 2.0)
        } else {
            (1e-3, 1.0)
        };
        // The legend (one line, "MG after") goes in a corner no curve crosses, or above them.
        let (corner, yhi) = {
            let (w, h) = area.dim_in_pixel();
            let px = (
                f64::from(w) - f64::from(Y_LABELS + 2 * MARGIN),
                f64::from(h) - f64::from(36 + 2 * MARGIN) - 20.0,
            );
            let label = format!("MG after = {} in", fmt_tick(mg_after));
            let lw = (label.chars().count() as f64 * 6.5 + 50.0) / px.0.max(1.0);
            let lh = 31.0 / px.1.max(1.0);
            let norm = |pts: &[(f64, f64)]| -> Vec<(f64, f64)> {
                pts.iter()
                    .map(|&(a, v)| {
                        (
                            (a + 270.0) / 360.0,
                            (v.max(ylo).ln() - ylo.ln()) / (yhi.ln() - ylo.ln()),
                        )
                    })
                    .collect()
            };
            let hline = (mg_after.max(ylo).ln() - ylo.ln()) / (yhi.ln() - ylo.ln());
            let (c, t) = super::legend_place(&[norm(&before), norm(&after)], &[hline], lw, lh);
            (c, super::grow_top(ylo, yhi, t, true))
        };
        let mut chart = ChartBuilder::on(area)
            .margin(MARGIN)
            .caption("Largest gap component per node", (FONT, 14))
            .x_label_area_size(36)
            .y_label_area_size(Y_LABELS)
            .build_cartesian_2d(-270.0..90.0, LogAxis { lo: ylo, hi: yhi })?;
        chart
            .configure_mesh()
            .x_desc("node angle atan2(z, y) (deg)")
            .y_desc("gap (in)")
            .x_labels(13)
            .x_label_formatter(&|v| fmt_tick(*v))
            .y_label_formatter(&|v| fmt_tick(*v))
            .label_style((FONT, 12))
            .axis_desc_style((FONT, 14))
            .light_line_style(RGBColor(245, 245, 245))
            .bold_line_style(RGBColor(225, 225, 225))
            .draw()?;
        for &j in &meth.actuators {
            let a = display_angle(g.stations[j]);
            chart.draw_series([PathElement::new(
                vec![(a, ylo), (a, yhi)],
                RGBColor(200, 200, 200).stroke_width(1),
            )])?;
        }
        chart.draw_series(LineSeries::new(before, BEFORE.stroke_width(2)))?;
        chart.draw_series(LineSeries::new(after, AFTER.stroke_width(2)))?;
        if mg_after > 0.0 {
            chart
                .draw_series(DashedLineSeries::new(
                    [(-270.0, mg_after), (90.0, mg_after)],
                    6,
                    4,
                    BLACK.stroke_width(1),
                ))?
                .label(format!("MG after = {} in", fmt_tick(mg_after)))
                .legend(|(x, y)| {
                    DashedPathElement::new(vec![(x, y), (x + 24, y)], 6, 3, BLACK.stroke_width(1))
                });
            chart
                .configure_series_labels()
                .position(corner.position())
                .background_style(WHITE.mix(0.85))
                .border_style(RGBColor(160, 160, 160))
                .label_font((FONT, 12))
                .draw()?;
        }
        Ok(())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn nice_factors() {
        assert_eq!(nice_floor(5.9), 5.0);
        assert_eq!(nice_floor(49.0), 20.0);
        assert_eq!(nice_floor(1.0), 1.0);
        assert!((nice_floor(0.37) - 0.2).abs() < 1e-12);
    }

    #[test]
    fn angles_keep_the_lower_arc_contiguous() {
        assert!((display_angle([1.0, 0.0]) - 0.0).abs() < 1e-12);
        assert!((display_angle([0.0, -1.0]) + 90.0).abs() < 1e-12);
        // -192 deg is 168 deg by atan2; shown as -192.
        let t = (-192f64).to_radians();
        assert!((display_angle([t.cos(), t.sin()]) + 192.0).abs() < 1e-9);
        let t = 12f64.to_radians();
        assert!((display_angle([t.cos(), t.sin()]) - 12.0).abs() < 1e-9);
    }
}
