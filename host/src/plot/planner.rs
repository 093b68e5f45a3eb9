//! The planner's quality-versus-cost figure: mean MG against mean LP solves per plan (log
//! scale), one point per setting of `sapo bench planner`'s grid, one series per policy and
//! swap mode (its front, the settings no cheaper one of the series beats, joined), the reference methods (greedy, uniform, exact)
//! as dashed horizontal lines. The legend sits in its own panel right of the plot, so that it
//! covers no point.
//!
//! Input: the CSV `sapo bench planner --csv` writes (`kind,policy,beam,check_top,swap,
//! swap_top,lp_budget,mean_mg,lp_solves,median_us,cut`; `kind` is `setting` or `reference`).

use super::{
    colour, fmt_tick, write_figure, DrawResult, Figure, LogAxis, PlotError, Written, FONT,
};
use plotters::coord::Shift;
use plotters::prelude::*;
use serde::Deserialize;
use std::ops::Range;
use std::path::Path;

/// One setting of the grid.
#[derive(Clone, Debug, PartialEq)]
pub struct FrontPoint {
    /// The series: `sapo-rl, swap best`.
    pub series: String,
    /// Mean LP solves per plan.
    pub lp_solves: f64,
    /// Mean max gap.
    pub mg: f64,
}

/// The figure's content.
#[derive(Clone, Debug, PartialEq)]
pub struct FrontFigure {
    /// The grid's settings.
    pub points: Vec<FrontPoint>,
    /// `(name, mean MG)` of the reference methods.
    pub references: Vec<(String, f64)>,
    /// Title.
    pub title: String,
    /// Width and height in pixels.
    pub size: (u32, u32),
}

#[derive(Deserialize)]
struct CsvRow {
    kind: String,
    policy: String,
    #[allow(dead_code)]
    beam: u8,
    #[allow(dead_code)]
    check_top: u8,
    swap: String,
    mean_mg: f64,
    lp_solves: f64,
}

impl FrontFigure {
    /// Reads the grid CSV.
    pub fn read_csv(path: &Path, title: Option<String>) -> Result<FrontFigure, PlotError> {
        let parse = |msg: String| PlotError::Parse {
            path: path.to_path_buf(),
            msg,
        };
        let mut r = csv::Reader::from_path(path).map_err(|e| match e.into_kind() {
            csv::ErrorKind::Io(source) => PlotError::Io {
                path: path.to_path_buf(),
                source,
            },
            k => parse(format!("{k:?}")),
        })?;
        let (mut points, mut references) = (Vec::new(), Vec::new());
        for (i, row) in r.deserialize::<CsvRow>().enumerate() {
            let row = row.map_err(|e| parse(format!("row {}: {e}", i + 1)))?;
            if !(row.mean_mg.is_finite() && row.mean_mg > 0.0) {
                return Err(parse(format!(
                    "row {}: mean_mg {} is not a positive gap",
                    i + 1,
                    row.mean_mg
                )));
            }
            match row.kind.as_str() {
                "setting" => {
                    if !(row.lp_solves.is_finite() && row.lp_solves >= 1.0) {
                        return Err(parse(format!(
                            "row {}: lp_solves {} is not a count >= 1",
                            i + 1,
                            row.lp_solves
                        )));
                    }
                    points.push(FrontPoint {
                        series: format!("{}, swap {}", row.policy, row.swap),
                        lp_solves: row.lp_solves,
                        mg: row.mean_mg,
                    });
                }
                "reference" => references.push((row.policy, row.mean_mg)),
                k => {
                    return Err(parse(format!(
                        "row {}: kind {k:?} (setting or reference)",
                        i + 1
                    )))
                }
            }
        }
        if points.is_empty() {
            return Err(PlotError::Input(format!(
                "{}: no settings to draw",
                path.display()
            )));
        }
        Ok(FrontFigure {
            points,
            references,
            title: title.unwrap_or_else(|| "Planner: mean MG against LP solves per plan".into()),
            size: (1200, 700),
        })
    }

    /// The series in order of first appearance.
    pub fn series(&self) -> Vec<String> {
        let mut out: Vec<String> = Vec::new();
        for p in &self.points {
            if !out.contains(&p.series) {
                out.push(p.series.clone());
            }
        }
        out
    }

    fn ranges(&self) -> (Range<f64>, Range<f64>) {
        let (x0, x1) = self
            .points
            .iter()
            .fold((f64::INFINITY, 0.0f64), |(a, b), p| {
                (a.min(p.lp_solves), b.max(p.lp_solves))
            });
        let ys = self
            .points
            .iter()
            .map(|p| p.mg)
            .chain(self.references.iter().map(|r| r.1));
        let (y0, y1) = ys.fold((f64::INFINITY, 0.0f64), |(a, b), y| (a.min(y), b.max(y)));
        let span = (y1 - y0).max(1e-6 * y1.max(1e-9));
        (
            (x0 / 1.3)..(x1 * 1.3),
            (y0 - 0.06 * span).max(0.0)..(y1 + 0.06 * span),
        )
    }
}

impl Figure for FrontFigure {
    fn size(&self) -> (u32, u32) {
        self.size
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        let root = root.titled(&self.title, (FONT, 22))?;
        let w = root.dim_in_pixel().0;
        let (plot, legend) = root.split_horizontally(w.saturating_sub(300));
        let (xr, yr) = self.ranges();
        let mut chart = ChartBuilder::on(&plot)
            .margin(12)
            .x_label_area_size(44)
            .y_label_area_size(70)
            .build_cartesian_2d(
                LogAxis {
                    lo: xr.start,
                    hi: xr.end,
                },
                yr,
            )?;
        chart
            .configure_mesh()
            .x_desc("mean LP solves per plan (log scale)")
            .y_desc("mean max gap")
            .x_label_formatter(&|v| fmt_tick(*v))
            .y_label_formatter(&|v| fmt_tick(*v))
            .label_style((FONT, 14))
            .axis_desc_style((FONT, 16))
            .draw()?;
        let series = self.series();
        let mut entries: Vec<(String, RGBColor, bool)> = Vec::new();
        for (i, name) in series.iter().enumerate() {
            let c = colour(i);
            let mut pts: Vec<(f64, f64)> = self
                .points
                .iter()
                .filter(|p| &p.series == name)
                .map(|p| (p.lp_solves, p.mg))
                .collect();
            pts.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
            // The series' front: the settings no cheaper one beats.
            let mut front: Vec<(f64, f64)> = Vec::new();
            for &p in &pts {
                if front.last().is_none_or(|l| p.1 < l.1) {
                    front.push(p);
                }
            }
            chart.draw_series(LineSeries::new(front, c.stroke_width(2)))?;
            chart.draw_series(pts.iter().map(|&p| Circle::new(p, 4, c.filled())))?;
            entries.push((name.clone(), c, false));
        }
        for (j, (name, mg)) in self.references.iter().enumerate() {
            let c = colour(series.len() + j);
            let (lo, hi) = (xr.start, xr.end);
            chart.draw_series(DashedLineSeries::new(
                vec![(lo, *mg), (hi, *mg)],
                6,
                4,
                c.stroke_width(2),
            ))?;
            entries.push((format!("{name} {}", fmt_tick(*mg)), c, true));
        }
        // The legend panel.
        let mut y = 40;
        for (name, c, dashed) in entries {
            if dashed {
                for k in 0..3 {
                    let x = 10 + 10 * k;
                    legend.draw(&PathElement::new(
                        vec![(x, y), (x + 6, y)],
                        c.stroke_width(2),
                    ))?;
                }
            } else {
                legend.draw(&PathElement::new(vec![(10, y), (40, y)], c.stroke_width(1)))?;
                legend.draw(&Circle::new((25, y), 4, c.filled()))?;
            }
            legend.draw(&Text::new(name, (48, y - 8), (FONT, 15)))?;
            y += 26;
        }
        Ok(())
    }
}

/// Writes the figure to `PREFIX.png` and `PREFIX.svg`.
pub fn plot_front(fig: &FrontFigure, prefix: &Path) -> Result<Written, PlotError> {
    write_figure(fig, prefix)
}
