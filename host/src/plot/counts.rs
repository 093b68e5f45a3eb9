//! Figure 14: box plots of the number of actuators an episode needed to reach an MG
//! specification, one group per spec, one box per method (SAPO-RL, greedy, exact, ...) side by
//! side in the method's colour.
//!
//! Each box spans the quartiles (linear interpolation between order statistics, numpy's
//! default), the black bar is the median, the black cross the mean. Whiskers are Tukey's:
//! they reach the most extreme counts within 1.5 IQR of the box; counts beyond are drawn as
//! hollow circles (outliers).
//!
//! Input is a list of [`CountSample`]s: from evaluation JSON files of spec-mode runs (one file
//! per method and spec, the count of a pair = the length of its `actuators`), or from a CSV
//! table `method,spec,pair,count`. A pair whose final MG is still above the spec (the spec
//! cannot be met even with every actuator) is counted with the actuators it used, and the
//! figure notes how many such pairs there are.

use super::{
    colour, fmt_tick, write_figure, CategoryAxis, DrawResult, EvalFile, Figure, PlotError, Written,
    FONT,
};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;

/// The number of actuators one method used on one pair at one spec.
#[derive(Clone, Debug, PartialEq)]
pub struct CountSample {
    /// Method label, e.g. `SAPO-RL`.
    pub method: String,
    /// The MG specification (inches).
    pub spec: f64,
    /// The pair (`source->target`).
    pub pair: String,
    /// Number of actuators chosen.
    pub count: usize,
    /// Whether the final MG met the spec.
    pub reached: bool,
}

/// Relative slack when comparing an MG with its spec (the LP's own tolerance is far tighter).
const SPEC_SLACK: f64 = 1e-9;

/// The samples of one spec-mode evaluation file.
pub fn samples_from_eval(method: &str, spec: f64, eval: &EvalFile) -> Vec<CountSample> {
    eval.pairs
        .iter()
        .map(|p| CountSample {
            method: method.to_string(),
            spec,
            pair: p.name.clone(),
            count: p.actuators.len(),
            reached: p.mg <= spec * (1.0 + SPEC_SLACK),
        })
        .collect()
}

/// Reads a CSV table with the header `method,spec,pair,count` (a `reached` column, `true` or
/// `false`, is optional; without it every sample counts as reached).
pub fn read_table(path: &Path) -> Result<Vec<CountSample>, PlotError> {
    let file = std::fs::File::open(path).map_err(|source| PlotError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse_table(file).map_err(|msg| PlotError::Parse {
        path: path.to_path_buf(),
        msg,
    })
}

/// Parses the table of [`read_table`] from any reader.
pub fn parse_table<R: std::io::Read>(reader: R) -> Result<Vec<CountSample>, String> {
    let mut rdr = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .from_reader(reader);
    let header = rdr
        .headers()
        .map_err(|e| format!("cannot read the header: {e}"))?
        .clone();
    let col = |name: &str| header.iter().position(|h| h == name);
    let (Some(im), Some(is), Some(ip), Some(ic)) =
        (col("method"), col("spec"), col("pair"), col("count"))
    else {
        return Err("expected the header method,spec,pair,count".into());
    };
    let ir = col("reached");
    let mut out = Vec::new();
    for (k, rec) in rdr.records().enumerate() {
        let line = k + 2;
        let rec = rec.map_err(|e| format!("line {line}: {e}"))?;
        let get = |i: usize| rec.get(i).unwrap_or("");
        let method = get(im);
        if method.is_empty() {
            return Err(format!("line {line}: empty method"));
        }
        let spec: f64 = get(is)
            .parse()
            .ok()
            .filter(|s: &f64| s.is_finite() && *s > 0.0)
            .ok_or_else(|| format!("line {line}: spec `{}` is not a positive number", get(is)))?;
        let count: usize = get(ic)
            .parse()
            .map_err(|_| format!("line {line}: count `{}` is not a whole number", get(ic)))?;
        let reached = match ir.map(get) {
            None | Some("") | Some("true") | Some("1") => true,
            Some("false") | Some("0") => false,
            Some(other) => return Err(format!("line {line}: reached `{other}` is not true/false")),
        };
        out.push(CountSample {
            method: method.to_string(),
            spec,
            pair: get(ip).to_string(),
            count,
            reached,
        });
    }
    if out.is_empty() {
        return Err("no data rows".into());
    }
    Ok(out)
}

/// The five numbers, whiskers and outliers of one box.
#[derive(Clone, Debug, PartialEq)]
pub struct BoxStats {
    /// Smallest value.
    pub min: f64,
    /// First quartile.
    pub q1: f64,
    /// Median.
    pub median: f64,
    /// Third quartile.
    pub q3: f64,
    /// Largest value.
    pub max: f64,
    /// Arithmetic mean.
    pub mean: f64,
    /// Lower whisker: the smallest value >= q1 - 1.5 IQR.
    pub whisker_lo: f64,
    /// Upper whisker: the largest value <= q3 + 1.5 IQR.
    pub whisker_hi: f64,
    /// Values outside the whiskers.
    pub outliers: Vec<f64>,
}

impl BoxStats {
    /// Statistics of `values` (`None` when empty or when a value is not finite).
    pub fn of(values: &[f64]) -> Option<BoxStats> {
        if values.is_empty() || values.iter().any(|v| !v.is_finite()) {
            return None;
        }
        let mut v = values.to_vec();
        v.sort_by(f64::total_cmp);
        let q = |p: f64| {
            let h = p * (v.len() - 1) as f64;
            let lo = h.floor() as usize;
            let hi = (lo + 1).min(v.len() - 1);
            v[lo] + (h - lo as f64) * (v[hi] - v[lo])
        };
        let (q1, median, q3) = (q(0.25), q(0.5), q(0.75));
        let iqr = q3 - q1;
        let (flo, fhi) = (q1 - 1.5 * iqr, q3 + 1.5 * iqr);
        let inside = v.iter().copied().filter(|x| (flo..=fhi).contains(x));
        let whisker_lo = inside.clone().fold(f64::INFINITY, f64::min);
        let whisker_hi = inside.fold(f64::NEG_INFINITY, f64::max);
        Some(BoxStats {
            min: v[0],
            q1,
            median,
            q3,
            max: v[v.len() - 1],
            mean: v.iter().sum::<f64>() / v.len() as f64,
            whisker_lo,
            whisker_hi,
            outliers: v
                .iter()
                .copied()
                .filter(|x| !(flo..=fhi).contains(x))
                .collect(),
        })
    }
}

/// Figure 14: actuator counts per spec and method.
#[derive(Clone, Debug, PartialEq)]
pub struct CountsFigure {
    /// All samples; methods keep their order of first appearance, specs are sorted.
    pub samples: Vec<CountSample>,
    /// Overall title; `None` gives a default.
    pub title: Option<String>,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
}

impl CountsFigure {
    /// The figure at 1200 x 550 px with the default title.
    pub fn new(samples: Vec<CountSample>) -> CountsFigure {
        CountsFigure {
            samples,
            title: None,
            width: 1200,
            height: 550,
        }
    }

    /// Methods in order of first appearance.
    pub fn methods(&self) -> Vec<String> {
        let mut out: Vec<String> = Vec::new();
        for s in &self.samples {
            if !out.contains(&s.method) {
                out.push(s.method.clone());
            }
        }
        out
    }

    /// Distinct specs, ascending.
    pub fn specs(&self) -> Vec<f64> {
        let mut out: Vec<f64> = self.samples.iter().map(|s| s.spec).collect();
        out.sort_by(f64::total_cmp);
        out.dedup_by(|a, b| same_spec(*a, *b));
        out
    }

    /// The box of one method at one spec (`None` without samples).
    pub fn stats(&self, method: &str, spec: f64) -> Option<BoxStats> {
        let v: Vec<f64> = self
            .samples
            .iter()
            .filter(|s| s.method == method && same_spec(s.spec, spec))
            .map(|s| s.count as f64)
            .collect();
        BoxStats::of(&v)
    }

    /// Checks there is something to draw.
    pub fn validate(&self) -> Result<(), PlotError> {
        if self.samples.is_empty() {
            return Err(PlotError::Input("no actuator counts to plot".into()));
        }
        if let Some(s) = self
            .samples
            .iter()
            .find(|s| !s.spec.is_finite() || s.spec <= 0.0)
        {
            return Err(PlotError::Input(format!(
                "method {}: spec {} is not positive",
                s.method, s.spec
            )));
        }
        Ok(())
    }
}

/// Specs are typed by hand (0.03) or computed; treat values equal to 1e-9 relative as one.
fn same_spec(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-9 * a.abs().max(b.abs())
}

/// Draws the figure and writes `PREFIX.png` and `PREFIX.svg`.
pub fn plot_counts(fig: &CountsFigure, prefix: &Path) -> Result<Written, PlotError> {
    fig.validate()?;
    write_figure(fig, prefix)
}

/// Fraction of a group's width the boxes of all methods share.
const GROUP_FILL: f64 = 0.8;

impl Figure for CountsFigure {
    fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        let methods = self.methods();
        let specs = self.specs();
        let sizes: Vec<usize> = methods
            .iter()
            .flat_map(|m| {
                specs.iter().map(move |&p| {
                    self.samples
                        .iter()
                        .filter(|s| &s.method == m && same_spec(s.spec, p))
                        .count()
                })
            })
            .filter(|&k| k > 0)
            .collect();
        let (lo, hi) = (
            sizes.iter().copied().min().unwrap_or(0),
            sizes.iter().copied().max().unwrap_or(0),
        );
        let per_box = if lo == hi {
            format!("{lo} pairs per box")
        } else {
            format!("{lo}-{hi} pairs per box")
        };
        let title = self.title.clone().unwrap_or_else(|| {
            format!("Number of actuators needed to reach the MG specification ({per_box})")
        });
        let root = root.titled(&title, (FONT, 22))?;
        let unreached: usize = self.samples.iter().filter(|s| !s.reached).count();
        let (plot_area, note_area) = if unreached > 0 {
            let h = root.dim_in_pixel().1;
            let (a, b) = root.split_vertically(h.saturating_sub(28));
            (a, Some(b))
        } else {
            (root.clone(), None)
        };
        let max_count = self.samples.iter().map(|s| s.count).max().unwrap_or(1) as f64;
        let nm = methods.len().max(1) as f64;
        let slot = GROUP_FILL / nm;
        // Boxes no wider than with three methods, so that one or two do not fill the group.
        let half = 0.36 * GROUP_FILL / nm.max(3.0);
        // The legend goes in a corner no box, whisker or outlier reaches, or above them all.
        let (corner, y_top) = {
            let (w, h) = plot_area.dim_in_pixel();
            let px = (f64::from(w) - 65.0 - 30.0, f64::from(h) - 50.0 - 30.0);
            let (ylo, yhi) = (-0.2, max_count + 1.0);
            let groups = specs.len().max(1) as f64;
            let nx = |x: f64| (x + 0.5) / groups;
            let ny = |y: f64| (y - ylo) / (yhi - ylo);
            let mut shapes: Vec<Vec<(f64, f64)>> = Vec::new();
            for (j, method) in methods.iter().enumerate() {
                let dx = (j as f64 - (nm - 1.0) / 2.0) * slot;
                for (i, &spec) in specs.iter().enumerate() {
                    if let Some(b) = self.stats(method, spec) {
                        let x = i as f64 + dx;
                        let top = b.outliers.iter().fold(b.whisker_hi, |a, &o| a.max(o));
                        let bot = b.outliers.iter().fold(b.whisker_lo, |a, &o| a.min(o));
                        for xx in [x - half, x, x + half] {
                            shapes.push(vec![(nx(xx), ny(bot)), (nx(xx), ny(top))]);
                        }
                    }
                }
            }
            let entries = methods.len() + 2;
            let chars = methods
                .iter()
                .map(|m| m.chars().count())
                .chain([24])
                .max()
                .unwrap_or(0);
            let lw = (chars as f64 * 8.0 + 50.0) / px.0.max(1.0);
            let lh = (entries as f64 * 21.0 + 12.0) / px.1.max(1.0);
            let (c, t) = super::legend_place(&shapes, &[], lw, lh);
            (c, super::grow_top(ylo, yhi, t, false))
        };
        let mut chart = ChartBuilder::on(&plot_area)
            .margin(15)
            .x_label_area_size(50)
            .y_label_area_size(65)
            .build_cartesian_2d(
                CategoryAxis {
                    groups: specs.len(),
                },
                -0.2..y_top,
            )?;
        let spec_labels = specs.clone();
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_desc("MG specification (in)")
            .y_desc("number of actuators")
            .x_label_formatter(&|v| {
                let i = v.round();
                if i >= 0.0 && (v - i).abs() < 1e-9 {
                    spec_labels
                        .get(i as usize)
                        .map(|s| fmt_tick(*s))
                        .unwrap_or_default()
                } else {
                    String::new()
                }
            })
            .y_label_formatter(&|v| fmt_tick(*v))
            .y_labels((max_count as usize + 2).min(20))
            .label_style((FONT, 14))
            .axis_desc_style((FONT, 16))
            .light_line_style(TRANSPARENT)
            .bold_line_style(RGBColor(215, 215, 215))
            .draw()?;

        let mut any_outlier = false;
        for (j, method) in methods.iter().enumerate() {
            let c = colour(j);
            let dx = (j as f64 - (nm - 1.0) / 2.0) * slot;
            let mut elems: Vec<DynElement<'static, DB, (f64, f64)>> = Vec::new();
            for (i, &spec) in specs.iter().enumerate() {
                let Some(b) = self.stats(method, spec) else {
                    continue;
                };
                let x = i as f64 + dx;
                let whisker = c.stroke_width(2);
                elems
                    .push(PathElement::new(vec![(x, b.whisker_lo), (x, b.q1)], whisker).into_dyn());
                elems
                    .push(PathElement::new(vec![(x, b.q3), (x, b.whisker_hi)], whisker).into_dyn());
                for w in [b.whisker_lo, b.whisker_hi] {
                    elems.push(
                        PathElement::new(vec![(x - half / 2.0, w), (x + half / 2.0, w)], whisker)
                            .into_dyn(),
                    );
                }
                // A box of zero height (all counts equal) still shows as a thick bar.
                elems.push(
                    Rectangle::new([(x - half, b.q1), (x + half, b.q3)], c.mix(0.35).filled())
                        .into_dyn(),
                );
                elems.push(
                    Rectangle::new([(x - half, b.q1), (x + half, b.q3)], c.stroke_width(2))
                        .into_dyn(),
                );
                elems.push(
                    PathElement::new(
                        vec![(x - half, b.median), (x + half, b.median)],
                        BLACK.stroke_width(3),
                    )
                    .into_dyn(),
                );
                for &o in &b.outliers {
                    any_outlier = true;
                    elems.push(Circle::new((x, o), 4, c.stroke_width(2)).into_dyn());
                }
            }
            chart
                .draw_series(elems)?
                .label(method.as_str())
                .legend(move |(x, y)| {
                    Rectangle::new([(x, y - 6), (x + 18, y + 6)], c.mix(0.6).filled())
                });
        }
        let mut means = Vec::new();
        for (j, method) in methods.iter().enumerate() {
            let dx = (j as f64 - (nm - 1.0) / 2.0) * slot;
            for (i, &spec) in specs.iter().enumerate() {
                if let Some(b) = self.stats(method, spec) {
                    means.push((i as f64 + dx, b.mean));
                }
            }
        }
        chart
            .draw_series(
                means
                    .into_iter()
                    .map(|p| Cross::new(p, 6, BLACK.stroke_width(2))),
            )?
            .label("mean")
            .legend(|(x, y)| Cross::new((x + 9, y), 6, BLACK.stroke_width(2)));
        if any_outlier {
            // An empty series only to get a legend entry for the outlier marker.
            chart
                .draw_series(std::iter::empty::<Circle<(f64, f64), i32>>())?
                .label("outlier (beyond 1.5 IQR)")
                .legend(|(x, y)| Circle::new((x + 9, y), 4, BLACK.stroke_width(2)));
        }
        chart
            .configure_series_labels()
            .position(corner.position())
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(160, 160, 160))
            .label_font((FONT, 15))
            .draw()?;
        if let Some(note) = note_area {
            let (w, h) = note.dim_in_pixel();
            let text = format!(
                "{unreached} sample(s) did not reach their spec; they are counted with the actuators they used."
            );
            super::draw_centred(&note, &text, (w as i32 / 2, h as i32 / 2), 14.0)?;
        }
        Ok(())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn quartiles_and_tukey_whiskers() {
        // numpy: percentile([1,2,3,4,5,6,7,8,30], [25,50,75]) = 3, 5, 7; IQR 4, fences -3 and 13.
        let b = BoxStats::of(&[5.0, 1.0, 2.0, 3.0, 4.0, 6.0, 7.0, 8.0, 30.0]).unwrap();
        assert_eq!((b.q1, b.median, b.q3), (3.0, 5.0, 7.0));
        assert_eq!((b.whisker_lo, b.whisker_hi), (1.0, 8.0));
        assert_eq!(b.outliers, vec![30.0]);
        assert_eq!((b.min, b.max), (1.0, 30.0));
        assert!((b.mean - 66.0 / 9.0).abs() < 1e-12);
        // Interpolated quartiles: percentile([1,2,3,4], 25) = 1.75.
        let b = BoxStats::of(&[4.0, 3.0, 2.0, 1.0]).unwrap();
        assert_eq!((b.q1, b.median, b.q3), (1.75, 2.5, 3.25));
        assert!(BoxStats::of(&[]).is_none());
    }

    #[test]
    fn table_round_trip_and_errors() {
        let t =
            "method,spec,pair,count\ngreedy,0.03,a->b,4\nexact,0.03,a->b,3\ngreedy,0.025,a->b,5\n";
        let s = parse_table(t.as_bytes()).unwrap();
        assert_eq!(s.len(), 3);
        let fig = CountsFigure::new(s);
        assert_eq!(
            fig.methods(),
            vec!["greedy".to_string(), "exact".to_string()]
        );
        assert_eq!(fig.specs(), vec![0.025, 0.03]);
        assert_eq!(fig.stats("greedy", 0.03).unwrap().median, 4.0);
        let bad = "method,spec,pair,count\ngreedy,0.03,a->b,four\n";
        assert!(parse_table(bad.as_bytes()).unwrap_err().contains("line 2"));
    }
}
