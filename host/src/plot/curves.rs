//! Learning curves (the paper's figures 7, 8, 11 and 12): mean MG and mean RMSG over the
//! training, the validation or the test pairs against the training episode, the gradient
//! updates (pre-training included) or wall-clock time (for the equal-budget comparison with
//! PPO), one line per run, two panels side by side, with baselines (greedy, uniform, exact)
//! as labelled horizontal dashed lines.
//!
//! Input is one training log per run, a CSV file with the header
//! `episode,train_mg,train_rmsg,test_mg,test_rmsg,wall_s` (extra columns are ignored except
//! `val_mg`, `val_rmsg` for the validation split and `updates` for the updates axis; the
//! `wall_s` column may be absent when the x axis is the episode). An empty or `nan` cell means
//! "not measured at this episode" (a log that evaluates the test pairs every k episodes leaves
//! the test cells of the other rows empty); such points are skipped, not drawn as zero.
//!
//! **Note** With [`CurvesFigure::smooth`] = w > 1 each line is the trailing mean of the last w
//! measured points, and the figure title says so.

use super::{
    colour, fmt_tick, grow_top, legend_place, write_figure, Corner, DrawResult, Figure, LogAxis,
    PlotError, Written, FONT,
};
use crate::plot::EvalFile;
use crate::Split;
use plotters::coord::ranged1d::ValueFormatter;
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::element::DashedPathElement;
use plotters::prelude::*;
use std::ops::Range;
use std::path::Path;

/// One line of a training log. `None` = not measured at this episode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LogRow {
    /// Training episode (1-based or 0-based, as the trainer writes it).
    pub episode: f64,
    /// Mean MG over the training pairs (inches).
    pub train_mg: Option<f64>,
    /// Mean RMSG over the training pairs (inches).
    pub train_rmsg: Option<f64>,
    /// Mean MG over the test pairs (inches).
    pub test_mg: Option<f64>,
    /// Mean RMSG over the test pairs (inches).
    pub test_rmsg: Option<f64>,
    /// Wall-clock seconds since the start of training.
    pub wall_s: Option<f64>,
    /// Mean MG over the validation pairings (the DQN trainers' selection set).
    pub val_mg: Option<f64>,
    /// Mean RMSG over the validation pairings.
    pub val_rmsg: Option<f64>,
    /// Gradient updates so far (pre-training included).
    pub updates: Option<f64>,
}

impl LogRow {
    /// A row of the six required columns (the optional ones not measured).
    pub fn new(
        episode: f64,
        train: (Option<f64>, Option<f64>),
        test: (Option<f64>, Option<f64>),
        wall_s: Option<f64>,
    ) -> LogRow {
        LogRow {
            episode,
            train_mg: train.0,
            train_rmsg: train.1,
            test_mg: test.0,
            test_rmsg: test.1,
            wall_s,
            val_mg: None,
            val_rmsg: None,
            updates: None,
        }
    }

    /// `(mg, rmsg)` of one split.
    pub fn metrics(&self, split: CurveSplit) -> (Option<f64>, Option<f64>) {
        match split {
            CurveSplit::Train => (self.train_mg, self.train_rmsg),
            CurveSplit::Validation => (self.val_mg, self.val_rmsg),
            CurveSplit::Test => (self.test_mg, self.test_rmsg),
        }
    }
}

/// Which pairs a curves figure shows.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CurveSplit {
    /// The data set's training pairs.
    Train,
    /// The held-out training pairings that select the checkpoint.
    Validation,
    /// The test pairs.
    Test,
}

impl From<Split> for CurveSplit {
    fn from(s: Split) -> Self {
        match s {
            Split::Train => CurveSplit::Train,
            Split::Test => CurveSplit::Test,
        }
    }
}

/// The training log of one run, with the label its lines get in the legend.
#[derive(Clone, Debug, PartialEq)]
pub struct Run {
    /// Legend label, e.g. `SAPO-RL`.
    pub label: String,
    /// Log lines in file order.
    pub rows: Vec<LogRow>,
}

/// The columns of a training log, in the order of [`LogRow`]'s fields (the first five are
/// required).
const COLUMNS: [&str; 9] = [
    "episode",
    "train_mg",
    "train_rmsg",
    "test_mg",
    "test_rmsg",
    "wall_s",
    "val_mg",
    "val_rmsg",
    "updates",
];

impl Run {
    /// Reads a training log CSV (see the module docs).
    pub fn read_csv(label: &str, path: &Path) -> Result<Run, PlotError> {
        let file = std::fs::File::open(path).map_err(|source| PlotError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::parse_csv(label, file).map_err(|msg| PlotError::Parse {
            path: path.to_path_buf(),
            msg,
        })
    }

    /// Parses a training log from any reader (see [`Run::read_csv`]).
    pub fn parse_csv<R: std::io::Read>(label: &str, reader: R) -> Result<Run, String> {
        let mut rdr = csv::ReaderBuilder::new()
            .trim(csv::Trim::All)
            .from_reader(reader);
        let header = rdr
            .headers()
            .map_err(|e| format!("cannot read the header: {e}"))?
            .clone();
        let mut idx = [None; 9];
        for (slot, name) in idx.iter_mut().zip(COLUMNS) {
            *slot = header.iter().position(|h| h == name);
        }
        // Every column but wall_s is required.
        if let Some(missing) = COLUMNS[..5].iter().zip(&idx).find(|(_, i)| i.is_none()) {
            return Err(format!(
                "no `{}` column (expected header {})",
                missing.0,
                COLUMNS[..6].join(",")
            ));
        }
        let mut rows = Vec::new();
        for (k, rec) in rdr.records().enumerate() {
            let line = k + 2;
            let rec = rec.map_err(|e| format!("line {line}: {e}"))?;
            let mut vals = [None; 9];
            for ((v, i), name) in vals.iter_mut().zip(idx).zip(COLUMNS) {
                if let Some(i) = i {
                    *v = parse_cell(rec.get(i).unwrap_or("")).map_err(|cell| {
                        format!("line {line}: `{name}` = `{cell}` is not a number")
                    })?;
                }
            }
            let episode = vals[0].ok_or_else(|| format!("line {line}: empty `episode`"))?;
            for (v, name) in vals[1..].iter().zip(&COLUMNS[1..]) {
                if v.is_some_and(|v| v < 0.0) {
                    return Err(format!("line {line}: negative `{name}`"));
                }
            }
            rows.push(LogRow {
                episode,
                train_mg: vals[1],
                train_rmsg: vals[2],
                test_mg: vals[3],
                test_rmsg: vals[4],
                wall_s: vals[5],
                val_mg: vals[6],
                val_rmsg: vals[7],
                updates: vals[8],
            });
        }
        if rows.is_empty() {
            return Err("no data rows".into());
        }
        Ok(Run {
            label: label.to_string(),
            rows,
        })
    }
}

/// An empty or `nan` cell is `None`; anything else must be a finite number.
fn parse_cell(s: &str) -> Result<Option<f64>, String> {
    if s.is_empty() || s.eq_ignore_ascii_case("nan") {
        return Ok(None);
    }
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(Some(v)),
        _ => Err(s.to_string()),
    }
}

/// A baseline drawn as a horizontal dashed line.
#[derive(Clone, Debug, PartialEq)]
pub struct Reference {
    /// Legend label, e.g. `greedy`.
    pub label: String,
    /// Its mean MG (inches).
    pub mg: f64,
    /// Its mean RMSG (inches); without it the RMSG panel has no line for this baseline.
    pub rmsg: Option<f64>,
}

impl Reference {
    /// The means of an evaluation file (`mean.mg`, `mean.rmsg`, or computed over its pairs).
    pub fn from_eval(label: &str, eval: &EvalFile) -> Option<Reference> {
        eval.mean().map(|m| Reference {
            label: label.to_string(),
            mg: m.mg,
            rmsg: m.rmsg,
        })
    }
}

/// A polyline `(x, y)` in display units.
pub type Points = Vec<(f64, f64)>;

/// What the x axis shows.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum XAxis {
    /// Training episode.
    #[default]
    Episode,
    /// Wall-clock time since the start of training (the `wall_s` column), for comparing runs
    /// of very different per-episode cost at an equal time budget.
    Wall,
    /// Gradient updates (the `updates` column), so that pre-training shows too.
    Updates,
}

/// Figure 7/8/11/12: learning curves of several runs on one split.
#[derive(Clone, Debug, PartialEq)]
pub struct CurvesFigure {
    /// The runs, one line each per panel.
    pub runs: Vec<Run>,
    /// Baselines drawn as dashed horizontal lines.
    pub references: Vec<Reference>,
    /// Which pairs' means to draw.
    pub split: CurveSplit,
    /// What the x axis shows.
    pub x: XAxis,
    /// Logarithmic gap axis (for runs that start orders of magnitude apart, like PPO).
    pub log_y: bool,
    /// Trailing moving-mean window in points (1 = raw).
    pub smooth: usize,
    /// Overall title; `None` gives a default naming the split.
    pub title: Option<String>,
    /// What clock the `wall_s` column measured (`wall-clock` or `CPU`), named on the time axis.
    pub clock: &'static str,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
}

impl CurvesFigure {
    /// The figure with default options: episode axis, linear, unsmoothed, 1200 x 500 px.
    pub fn new(
        runs: Vec<Run>,
        references: Vec<Reference>,
        split: impl Into<CurveSplit>,
    ) -> CurvesFigure {
        CurvesFigure {
            runs,
            references,
            split: split.into(),
            x: XAxis::Episode,
            log_y: false,
            smooth: 1,
            title: None,
            clock: "wall-clock",
            width: 1200,
            height: 500,
        }
    }

    /// The points `(x, mg)` and `(x, rmsg)` of one run, sorted by x and smoothed; on the wall
    /// axis x is in seconds, minutes or hours (chosen from the longest run).
    pub fn series(&self, run: &Run) -> (Points, Points) {
        let scale = self.x_unit().1;
        let mut mg = Vec::new();
        let mut rmsg = Vec::new();
        for r in &run.rows {
            let x = match self.x {
                XAxis::Episode => Some(r.episode),
                XAxis::Wall => r.wall_s.map(|s| s / scale),
                XAxis::Updates => r.updates,
            };
            let Some(x) = x else { continue };
            let (m, s) = r.metrics(self.split);
            if let Some(m) = m.filter(|v| !self.log_y || *v > 0.0) {
                mg.push((x, m));
            }
            if let Some(s) = s.filter(|v| !self.log_y || *v > 0.0) {
                rmsg.push((x, s));
            }
        }
        for s in [&mut mg, &mut rmsg] {
            s.sort_by(|a, b| a.0.total_cmp(&b.0));
            smooth_trailing(s, self.smooth);
        }
        (mg, rmsg)
    }

    /// The x axis label unit and the divisor from the logged value to it.
    fn x_unit(&self) -> (&'static str, f64) {
        match self.x {
            XAxis::Episode | XAxis::Updates => ("", 1.0),
            XAxis::Wall => {
                let max = self
                    .runs
                    .iter()
                    .flat_map(|r| r.rows.iter().filter_map(|r| r.wall_s))
                    .fold(0.0f64, f64::max);
                if max < 120.0 {
                    ("s", 1.0)
                } else if max < 7200.0 {
                    ("min", 60.0)
                } else {
                    ("h", 3600.0)
                }
            }
        }
    }

    /// Checks there is something to draw and the options make sense.
    pub fn validate(&self) -> Result<(), PlotError> {
        if self.runs.is_empty() {
            return Err(PlotError::Input("no run to plot".into()));
        }
        if self.smooth == 0 {
            return Err(PlotError::Input(
                "the smoothing window must be at least 1".into(),
            ));
        }
        for r in &self.references {
            let bad = |v: f64| !v.is_finite() || v < 0.0 || (self.log_y && v <= 0.0);
            if bad(r.mg) || r.rmsg.is_some_and(bad) {
                return Err(PlotError::Input(format!(
                    "reference {}: MG/RMSG must be finite and {}",
                    r.label,
                    if self.log_y {
                        "positive (log axis)"
                    } else {
                        "non-negative"
                    }
                )));
            }
        }
        for run in &self.runs {
            let (mg, rmsg) = self.series(run);
            if mg.is_empty() && rmsg.is_empty() {
                let why = match self.x {
                    XAxis::Wall => " with a wall_s value",
                    XAxis::Updates => " with an updates value",
                    XAxis::Episode => "",
                };
                return Err(PlotError::Input(format!(
                    "run {}: no {} MG or RMSG value{why} to plot",
                    run.label,
                    split_name(self.split)
                )));
            }
        }
        Ok(())
    }
}

fn split_name(s: CurveSplit) -> &'static str {
    match s {
        CurveSplit::Train => "training",
        CurveSplit::Validation => "validation",
        CurveSplit::Test => "test",
    }
}

/// Replaces each y by the mean of it and the `w - 1` points before it.
fn smooth_trailing(pts: &mut [(f64, f64)], w: usize) {
    if w <= 1 {
        return;
    }
    let ys: Vec<f64> = pts.iter().map(|p| p.1).collect();
    let mut sum = 0.0;
    for (i, p) in pts.iter_mut().enumerate() {
        sum += ys[i];
        if i >= w {
            sum -= ys[i - w];
        }
        p.1 = sum / (i + 1).min(w) as f64;
    }
}

/// Draws the figure and writes `PREFIX.png` and `PREFIX.svg`.
pub fn plot_curves(fig: &CurvesFigure, prefix: &Path) -> Result<Written, PlotError> {
    fig.validate()?;
    write_figure(fig, prefix)
}

/// One panel's content, in display units.
struct Panel {
    caption: &'static str,
    y_desc: &'static str,
    x_desc: String,
    lines: Vec<(String, RGBColor, Points)>,
    refs: Vec<(String, RGBColor, f64)>,
}

impl Panel {
    fn x_range(&self) -> Range<f64> {
        let (lo, hi) = self
            .lines
            .iter()
            .flat_map(|l| l.2.iter().map(|p| p.0))
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
                (a.min(x), b.max(x))
            });
        if !lo.is_finite() {
            return 0.0..1.0;
        }
        if hi > lo {
            lo..hi
        } else {
            lo - 0.5..hi + 0.5
        }
    }

    fn y_range(&self, log: bool) -> Range<f64> {
        let vals = self
            .lines
            .iter()
            .flat_map(|l| l.2.iter().map(|p| p.1))
            .chain(self.refs.iter().map(|r| r.2))
            .filter(|v| !log || *v > 0.0);
        let (lo, hi) = vals.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), y| {
            (a.min(y), b.max(y))
        });
        if !lo.is_finite() {
            return if log { 1e-3..1.0 } else { 0.0..1.0 };
        }
        if log {
            let (lo, hi) = if hi > lo {
                (lo, hi)
            } else {
                (lo / 2.0, hi * 2.0)
            };
            lo / 1.25..hi * 1.25
        } else {
            let span = if hi > lo { hi - lo } else { hi.abs().max(1e-3) };
            (lo - 0.06 * span).max(if lo >= 0.0 { 0.0 } else { f64::NEG_INFINITY })
                ..hi + 0.06 * span
        }
    }
}

impl Panel {
    /// The legend's labels, in drawing order.
    fn labels(&self) -> Vec<String> {
        self.lines
            .iter()
            .map(|l| l.0.clone())
            .chain(
                self.refs
                    .iter()
                    .map(|r| format!("{} ({})", r.0, fmt_tick(r.2))),
            )
            .collect()
    }

    /// Where the legend goes in a plot area of `px` pixels, and the y range that leaves it
    /// free: the first corner no curve or reference line crosses, else the upper right above
    /// the data (the y axis grown to make room).
    fn legend(&self, log: bool, px: (f64, f64)) -> (Corner, Range<f64>) {
        let (x, y) = (self.x_range(), self.y_range(log));
        let labels = self.labels();
        let chars = labels.iter().map(|l| l.chars().count()).max().unwrap_or(0);
        let w = ((chars as f64 * 7.5 + 50.0) / px.0.max(1.0)).min(0.9);
        let h = ((labels.len() as f64 * 19.0 + 12.0) / px.1.max(1.0)).min(0.9);
        let ny = |v: f64| {
            if log {
                (v.max(y.start).ln() - y.start.ln()) / (y.end.ln() - y.start.ln())
            } else {
                (v - y.start) / (y.end - y.start)
            }
        };
        let nx = |v: f64| (v - x.start) / (x.end - x.start);
        let lines: Vec<Vec<(f64, f64)>> = self
            .lines
            .iter()
            .map(|l| l.2.iter().map(|&(a, b)| (nx(a), ny(b))).collect())
            .collect();
        let hlines: Vec<f64> = self.refs.iter().map(|r| ny(r.2)).collect();
        let (corner, t) = legend_place(&lines, &hlines, w, h);
        (corner, y.start..grow_top(y.start, y.end, t, log))
    }
}

/// The plot area of a panel `dim` pixels in size (less the caption, margins and label areas
/// of [`draw_panel`]).
fn plot_px(dim: (u32, u32)) -> (f64, f64) {
    (
        f64::from(dim.0) - 72.0 - 24.0,
        f64::from(dim.1) - 45.0 - 24.0 - 26.0,
    )
}

impl Figure for CurvesFigure {
    fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        let mut title = self.title.clone().unwrap_or_else(|| {
            format!("Mean MG and RMSG over the {} pairs", split_name(self.split))
        });
        if self.smooth > 1 {
            title.push_str(&format!(" (moving mean of {} points)", self.smooth));
        }
        let root = root.titled(&title, (FONT, 22))?;
        let (unit, _) = self.x_unit();
        let x_desc = match self.x {
            XAxis::Episode => "episode".to_string(),
            XAxis::Wall => format!("training {} time ({unit})", self.clock),
            XAxis::Updates => "gradient updates (pre-training, then episodes)".to_string(),
        };
        let mut mg_panel = Panel {
            caption: "Maximum gap (MG)",
            y_desc: "mean MG (in)",
            x_desc: x_desc.clone(),
            lines: Vec::new(),
            refs: Vec::new(),
        };
        let mut rmsg_panel = Panel {
            caption: "Root-mean-square gap (RMSG)",
            y_desc: "mean RMSG (in)",
            x_desc,
            lines: Vec::new(),
            refs: Vec::new(),
        };
        for (i, run) in self.runs.iter().enumerate() {
            let (mg, rmsg) = self.series(run);
            mg_panel.lines.push((run.label.clone(), colour(i), mg));
            rmsg_panel.lines.push((run.label.clone(), colour(i), rmsg));
        }
        for (k, r) in self.references.iter().enumerate() {
            let c = colour(self.runs.len() + k);
            mg_panel.refs.push((r.label.clone(), c, r.mg));
            if let Some(s) = r.rmsg {
                rmsg_panel.refs.push((r.label.clone(), c, s));
            }
        }
        let panels = root.split_evenly((1, 2));
        for (area, panel) in panels.iter().zip([&mg_panel, &rmsg_panel]) {
            draw_panel(area, panel, self.log_y)?;
        }
        Ok(())
    }
}

fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    p: &Panel,
    log_y: bool,
) -> DrawResult<DB> {
    let mut b = ChartBuilder::on(area);
    b.caption(p.caption, (FONT, 17))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(72);
    let (corner, y) = p.legend(log_y, plot_px(area.dim_in_pixel()));
    let x = p.x_range();
    if log_y {
        let mut chart = b.build_cartesian_2d(
            x,
            LogAxis {
                lo: y.start,
                hi: y.end,
            },
        )?;
        fill_panel(&mut chart, p, corner)
    } else {
        let mut chart = b.build_cartesian_2d(x, y)?;
        fill_panel(&mut chart, p, corner)
    }
}

fn fill_panel<'a, DB, Y>(
    chart: &mut ChartContext<'a, DB, Cartesian2d<RangedCoordf64, Y>>,
    p: &Panel,
    corner: Corner,
) -> DrawResult<DB>
where
    DB: DrawingBackend + 'a,
    Y: Ranged<ValueType = f64> + ValueFormatter<f64>,
{
    let x_range = chart.x_range();
    chart
        .configure_mesh()
        .x_desc(p.x_desc.as_str())
        .y_desc(p.y_desc)
        .x_label_formatter(&|v| fmt_tick(*v))
        .y_label_formatter(&|v| fmt_tick(*v))
        .y_labels(12)
        .label_style((FONT, 13))
        .axis_desc_style((FONT, 15))
        .light_line_style(RGBColor(235, 235, 235))
        .bold_line_style(RGBColor(205, 205, 205))
        .draw()?;
    for (label, c, pts) in &p.lines {
        let style = c.stroke_width(2);
        chart
            .draw_series(LineSeries::new(pts.iter().copied(), style))?
            .label(label.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], style));
    }
    for (label, c, v) in &p.refs {
        let style = c.stroke_width(2);
        chart
            .draw_series(DashedLineSeries::new(
                [(x_range.start, *v), (x_range.end, *v)],
                10,
                6,
                style,
            ))?
            .label(format!("{label} ({})", fmt_tick(*v)))
            .legend(move |(x, y)| DashedPathElement::new(vec![(x, y), (x + 24, y)], 6, 4, style));
    }
    chart
        .configure_series_labels()
        .position(corner.position())
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(160, 160, 160))
        .label_font((FONT, 14))
        .draw()
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    const LOG: &str = "episode,train_mg,train_rmsg,test_mg,test_rmsg,wall_s\n\
                       1,0.05,0.02,,,0.5\n\
                       2,0.04,0.018,0.045,0.02,1.0\n\
                       3,0.03,0.015,nan,,1.5\n";

    #[test]
    fn empty_cells_are_not_measured() {
        let run = Run::parse_csv("a", LOG.as_bytes()).unwrap();
        assert_eq!(run.rows.len(), 3);
        assert_eq!(run.rows[0].test_mg, None);
        assert_eq!(run.rows[1].test_mg, Some(0.045));
        assert_eq!(run.rows[2].test_mg, None);
        let fig = CurvesFigure::new(vec![run], vec![], Split::Test);
        let (mg, rmsg) = fig.series(&fig.runs[0]);
        assert_eq!(mg, vec![(2.0, 0.045)]);
        assert_eq!(rmsg, vec![(2.0, 0.02)]);
    }

    #[test]
    fn bad_cells_name_the_line() {
        let bad = "episode,train_mg,train_rmsg,test_mg,test_rmsg\n1,0.1,x,0.1,0.1\n";
        let e = Run::parse_csv("a", bad.as_bytes()).unwrap_err();
        assert!(e.contains("line 2") && e.contains("train_rmsg"), "{e}");
        let missing = "episode,train_mg,test_mg,test_rmsg\n1,0.1,0.1,0.1\n";
        assert!(Run::parse_csv("a", missing.as_bytes())
            .unwrap_err()
            .contains("train_rmsg"));
    }

    #[test]
    fn trailing_mean() {
        let mut p = vec![(0.0, 1.0), (1.0, 3.0), (2.0, 5.0), (3.0, 7.0)];
        smooth_trailing(&mut p, 2);
        let ys: Vec<f64> = p.iter().map(|p| p.1).collect();
        assert_eq!(ys, vec![1.0, 2.0, 4.0, 6.0]);
    }

    /// A panel of `lines` and reference values `refs`.
    fn panel(lines: Vec<Points>, refs: Vec<f64>) -> Panel {
        Panel {
            caption: "",
            y_desc: "",
            x_desc: String::new(),
            lines: lines
                .into_iter()
                .enumerate()
                .map(|(i, l)| (format!("run {i}"), colour(i), l))
                .collect(),
            refs: refs
                .into_iter()
                .map(|v| ("greedy".to_string(), colour(9), v))
                .collect(),
        }
    }

    /// Whether the legend box at `corner` in y range `y` covers a point of `p`.
    fn covered(p: &Panel, corner: Corner, y: &Range<f64>, px: (f64, f64)) -> bool {
        let labels = p.labels();
        let chars = labels.iter().map(|l| l.chars().count()).max().unwrap_or(0);
        let (w, h) = (
            (chars as f64 * 7.5 + 50.0) / px.0,
            (labels.len() as f64 * 19.0 + 12.0) / px.1,
        );
        let (x0, x1, y0, y1) = corner.rect(w, h);
        let x = p.x_range();
        let n = |(a, b): (f64, f64)| {
            (
                (a - x.start) / (x.end - x.start),
                (b - y.start) / (y.end - y.start),
            )
        };
        p.lines.iter().flat_map(|l| l.2.iter()).any(|&q| {
            let (a, b) = n(q);
            a >= x0 && a <= x1 && b >= y0 && b <= y1
        }) || p.refs.iter().any(|r| {
            let b = n((0.0, r.2)).1;
            b >= y0 && b <= y1
        })
    }

    #[test]
    fn the_legend_covers_no_curve() {
        // On main the legend was always in the upper right: over a rising curve, and over a
        // reference line near the top wherever the curves were.
        let px = plot_px((600, 500));
        let rising: Points = (0..50)
            .map(|i| (i as f64, 0.01 + 0.001 * i as f64))
            .collect();
        let p = panel(vec![rising.clone()], vec![]);
        assert!(covered(&p, Corner::UpperRight, &p.y_range(false), px));
        let (c, y) = p.legend(false, px);
        assert_ne!(c, Corner::UpperRight);
        assert!(!covered(&p, c, &y, px), "{c:?}");
        // Curves in every corner and a reference across the top: the axis grows above them.
        let falling: Points = rising.iter().map(|&(x, y)| (x, 0.07 - y)).collect();
        let p = panel(vec![rising, falling], vec![0.058]);
        let (c, y) = p.legend(false, px);
        assert_eq!(c, Corner::UpperRight);
        assert!(y.end > p.y_range(false).end);
        assert!(!covered(&p, c, &y, px), "{y:?}");
    }

    #[test]
    fn wall_axis_needs_wall_values() {
        let no_wall = "episode,train_mg,train_rmsg,test_mg,test_rmsg\n1,0.1,0.1,0.1,0.1\n";
        let run = Run::parse_csv("ppo", no_wall.as_bytes()).unwrap();
        let mut fig = CurvesFigure::new(vec![run], vec![], Split::Train);
        assert!(fig.validate().is_ok());
        fig.x = XAxis::Wall;
        assert!(fig.validate().unwrap_err().to_string().contains("wall_s"));
    }
}
