//! Figures of the paper's section 4, drawn from plain data so that they are testable without
//! training: learning curves ([`curves`], figures 7, 8, 11, 12), the edge cross-section before
//! and after shape control ([`section`], figures 9 and 13) and box plots of the number of
//! actuators per MG specification ([`counts`], figure 14).
//!
//! Every figure implements [`Figure`] (a size and a `draw` generic over the plotters backend)
//! and is written by [`write_figure`] twice from the same drawing code: `PREFIX.png` (bitmap)
//! and `PREFIX.svg` (vector).
//!
//! This module also reads the evaluation JSON that `sapo eval --json` writes ([`EvalFile`]),
//! keeping only the fields the figures need, so that a figure does not break when the
//! evaluation gains fields.
//!
//! **Note** Text is rendered with plotters' `ttf` feature, which finds a sans-serif font
//! through fontconfig. [`write_figure`] checks that one resolves before drawing and fails with
//! [`PlotError::Font`] otherwise (install e.g. `fonts-dejavu-core`).

pub mod counts;
pub mod curves;
pub mod planner;
pub mod section;

use plotters::coord::ranged1d::{DefaultFormatting, KeyPointHint, KeyPointWeight};
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use serde::Deserialize;
use std::ffi::OsString;
use std::ops::Range;
use std::path::{Path, PathBuf};

/// Why a figure could not be made.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PlotError {
    /// An input file could not be read, or an output file or folder not created.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// An input file was read but its content is malformed.
    #[error("{path}: {msg}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        msg: String,
    },
    /// The inputs are inconsistent or leave nothing to draw.
    #[error("{0}")]
    Input(String),
    /// No sans-serif font could be loaded for the labels.
    #[error(
        "no usable sans-serif font for figure text ({0}); install one fontconfig can find, \
         e.g. the DejaVu fonts (/usr/share/fonts/truetype/dejavu)"
    )]
    Font(String),
    /// The backend failed while drawing or encoding.
    #[error("drawing {path} failed: {msg}")]
    Draw {
        /// The output file.
        path: PathBuf,
        /// The backend's message.
        msg: String,
    },
}

impl PlotError {
    /// True for errors caused by the user's input (malformed files, inconsistent options),
    /// which the CLI reports with exit code 2.
    pub fn is_input(&self) -> bool {
        matches!(self, PlotError::Parse { .. } | PlotError::Input(_))
            || matches!(self, PlotError::Io { source, .. } if source.kind() == std::io::ErrorKind::NotFound)
    }
}

/// A corner of a plot area for its legend.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Corner {
    /// Top right.
    UpperRight,
    /// Top left.
    UpperLeft,
    /// Bottom right.
    LowerRight,
    /// Bottom left.
    LowerLeft,
}

impl Corner {
    /// All four, in order of preference.
    pub const ALL: [Corner; 4] = [
        Corner::UpperRight,
        Corner::UpperLeft,
        Corner::LowerRight,
        Corner::LowerLeft,
    ];

    /// As plotters' position.
    pub fn position(self) -> SeriesLabelPosition {
        match self {
            Corner::UpperRight => SeriesLabelPosition::UpperRight,
            Corner::UpperLeft => SeriesLabelPosition::UpperLeft,
            Corner::LowerRight => SeriesLabelPosition::LowerRight,
            Corner::LowerLeft => SeriesLabelPosition::LowerLeft,
        }
    }

    /// The legend's box `(x0, x1, y0, y1)` in the unit square of the plot area (y up) for a
    /// legend `w` x `h` of the area, with a small margin around it.
    pub fn rect(self, w: f64, h: f64) -> (f64, f64, f64, f64) {
        let m = 0.02;
        let (x0, x1) = match self {
            Corner::UpperLeft | Corner::LowerLeft => (0.0, w + m),
            Corner::UpperRight | Corner::LowerRight => (1.0 - w - m, 1.0),
        };
        let (y0, y1) = match self {
            Corner::UpperRight | Corner::UpperLeft => (1.0 - h - m, 1.0),
            Corner::LowerRight | Corner::LowerLeft => (0.0, h + m),
        };
        (x0, x1, y0, y1)
    }
}

/// Where a legend goes so that it covers no data: the first [`Corner`] whose box (`w` x `h`,
/// fractions of the plot area) no line passes through, or, if every corner is taken, the upper
/// right with the returned headroom `t`: the y axis must grow so that the data's top lies at
/// `1 - t` of its height (see [`grow_top`]). `lines` are polylines and `hlines` horizontal
/// lines across the whole width, all in the unit square (y up).
pub fn legend_place(lines: &[Vec<(f64, f64)>], hlines: &[f64], w: f64, h: f64) -> (Corner, f64) {
    let covers = |c: Corner| {
        let (x0, x1, y0, y1) = c.rect(w, h);
        let inside = |(x, y): (f64, f64)| x >= x0 && x <= x1 && y >= y0 && y <= y1;
        hlines.iter().any(|&y| y >= y0 && y <= y1)
            || lines.iter().any(|l| {
                l.iter().any(|&p| inside(p))
                    || l.windows(2).any(|s| {
                        (1..16).any(|k| {
                            let t = k as f64 / 16.0;
                            inside((
                                s[0].0 + t * (s[1].0 - s[0].0),
                                s[0].1 + t * (s[1].1 - s[0].1),
                            ))
                        })
                    })
            })
    };
    match Corner::ALL.into_iter().find(|&c| !covers(c)) {
        Some(c) => (c, 0.0),
        None => (Corner::UpperRight, (h + 0.04).min(0.7)),
    }
}

/// The top of an axis `lo..hi` grown so that `hi` lies at `1 - t` of its height (`log`: in
/// log space).
pub fn grow_top(lo: f64, hi: f64, t: f64, log: bool) -> f64 {
    if t <= 0.0 {
        return hi;
    }
    if log {
        (lo.ln() + (hi.ln() - lo.ln()) / (1.0 - t)).exp()
    } else {
        lo + (hi - lo) / (1.0 - t)
    }
}

/// The result type of drawing calls on backend `DB`.
pub type DrawResult<DB> = Result<(), DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;

/// A figure that can be drawn on any plotters backend.
pub trait Figure {
    /// Width and height in pixels (SVG user units for the vector output).
    fn size(&self) -> (u32, u32);
    /// Draws the whole figure on `root` (already filled white).
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB>;
}

/// The two files one figure was written to.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Written {
    /// `PREFIX.png`.
    pub png: PathBuf,
    /// `PREFIX.svg`.
    pub svg: PathBuf,
}

/// `prefix` with `.ext` appended (not replacing: `fig.v2` gives `fig.v2.png`).
pub(crate) fn with_suffix(prefix: &Path, ext: &str) -> PathBuf {
    let mut s = OsString::from(prefix.as_os_str());
    s.push(".");
    s.push(ext);
    PathBuf::from(s)
}

/// Largest side accepted, to catch a typo before allocating a huge bitmap.
const MAX_SIDE: u32 = 8000;
/// Smallest side that leaves room for axes and labels.
const MIN_SIDE: u32 = 200;

/// Writes `fig` to `PREFIX.png` and `PREFIX.svg`, creating the parent folder if needed.
pub fn write_figure<F: Figure>(fig: &F, prefix: &Path) -> Result<Written, PlotError> {
    check_font()?;
    let (w, h) = fig.size();
    if !(MIN_SIDE..=MAX_SIDE).contains(&w) || !(MIN_SIDE..=MAX_SIDE).contains(&h) {
        return Err(PlotError::Input(format!(
            "figure size {w}x{h} px is outside {MIN_SIDE}..={MAX_SIDE} per side"
        )));
    }
    if prefix.as_os_str().is_empty() {
        return Err(PlotError::Input("empty output prefix".into()));
    }
    if let Some(parent) = prefix.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(|source| PlotError::Io {
            path: parent.to_path_buf(),
            source,
        })?;
    }
    let out = Written {
        png: with_suffix(prefix, "png"),
        svg: with_suffix(prefix, "svg"),
    };
    let draw_err = |path: &Path, msg: String| PlotError::Draw {
        path: path.to_path_buf(),
        msg,
    };
    {
        let root = BitMapBackend::new(&out.png, (w, h)).into_drawing_area();
        root.fill(&WHITE)
            .map_err(|e| draw_err(&out.png, e.to_string()))?;
        fig.draw(&root)
            .map_err(|e| draw_err(&out.png, e.to_string()))?;
        root.present()
            .map_err(|e| draw_err(&out.png, e.to_string()))?;
    }
    {
        let root = SVGBackend::new(&out.svg, (w, h)).into_drawing_area();
        root.fill(&WHITE)
            .map_err(|e| draw_err(&out.svg, e.to_string()))?;
        fig.draw(&root)
            .map_err(|e| draw_err(&out.svg, e.to_string()))?;
        root.present()
            .map_err(|e| draw_err(&out.svg, e.to_string()))?;
    }
    Ok(out)
}

/// The font family every figure uses.
pub(crate) const FONT: &str = "sans-serif";

/// Fails with [`PlotError::Font`] when no sans-serif font can be loaded (the bitmap backend
/// would otherwise fail in the middle of a drawing with a less helpful message).
pub fn check_font() -> Result<(), PlotError> {
    let font: FontDesc<'_> = (FONT, 12.0).into_font();
    match font.box_size("MG 0.0112 in") {
        Ok((w, _)) if w > 0 => Ok(()),
        Ok(_) => Err(PlotError::Font("the font has no glyph widths".into())),
        Err(e) => Err(PlotError::Font(e.to_string())),
    }
}

/// Series colours (the Tableau 10 palette), assigned in order.
pub(crate) const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

/// Colour number `i` (wrapping).
pub(crate) fn colour(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

/// A compact tick label: about three significant digits, no trailing zeros.
pub(crate) fn fmt_tick(v: f64) -> String {
    if !v.is_finite() {
        return String::new();
    }
    if v == 0.0 {
        return "0".into();
    }
    let a = v.abs();
    if !(1e-4..1e6).contains(&a) {
        return format!("{v:.1e}");
    }
    let digits = (2 - a.log10().floor() as i32).max(0) as usize;
    let s = format!("{v:.digits$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

/// Draws `text` centred at pixel `(x, y)` of `area`.
pub(crate) fn draw_centred<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    text: &str,
    (x, y): (i32, i32),
    size: f64,
) -> DrawResult<DB> {
    let style = TextStyle::from((FONT, size).into_font()).pos(Pos::new(HPos::Center, VPos::Center));
    area.draw(&Text::new(text.to_string(), (x, y), style))
}

/// A categorical axis: category `i` is centred on `i`, with labels (and ticks) only at the
/// category centres, whatever the number of categories.
#[derive(Clone, Copy, Debug)]
pub(crate) struct CategoryAxis {
    /// Number of categories.
    pub groups: usize,
}

impl Ranged for CategoryAxis {
    type FormatOption = DefaultFormatting;
    type ValueType = f64;

    fn map(&self, value: &f64, limit: (i32, i32)) -> i32 {
        let r = self.range();
        let t = (value - r.start) / (r.end - r.start);
        limit.0 + (t * f64::from(limit.1 - limit.0)).round() as i32
    }

    fn key_points<Hint: KeyPointHint>(&self, _hint: Hint) -> Vec<f64> {
        (0..self.groups).map(|i| i as f64).collect()
    }

    fn range(&self) -> Range<f64> {
        -0.5..self.groups.max(1) as f64 - 0.5
    }
}

/// A base-10 logarithmic axis over `lo..hi` (both > 0) whose labels sit at 1, 2 and 5 times
/// powers of ten (decades only when those would be too many) and whose light grid lines at
/// every integer multiple: plotters' own log axis labels decades only, which leaves a range
/// of less than two decades with one or two labels.
#[derive(Clone, Copy, Debug)]
pub(crate) struct LogAxis {
    /// Lower end (> 0).
    pub lo: f64,
    /// Upper end (> lo).
    pub hi: f64,
}

impl LogAxis {
    /// Every `mult x 10^k` inside the range.
    fn multiples(&self, mults: &[f64]) -> Vec<f64> {
        let (k0, k1) = (
            self.lo.log10().floor() as i32,
            self.hi.log10().ceil() as i32,
        );
        let mut out = Vec::new();
        for k in k0..=k1 {
            for &m in mults {
                let v = m * 10f64.powi(k);
                if v >= self.lo * (1.0 - 1e-12) && v <= self.hi * (1.0 + 1e-12) {
                    out.push(v);
                }
            }
        }
        out
    }
}

impl Ranged for LogAxis {
    type FormatOption = DefaultFormatting;
    type ValueType = f64;

    fn map(&self, value: &f64, limit: (i32, i32)) -> i32 {
        let (a, b) = (self.lo.log10(), self.hi.log10());
        let v = value.max(f64::MIN_POSITIVE).log10();
        let t = if b > a { (v - a) / (b - a) } else { 0.5 };
        limit.0 + (t * f64::from(limit.1 - limit.0)).round() as i32
    }

    fn key_points<Hint: KeyPointHint>(&self, hint: Hint) -> Vec<f64> {
        if !(self.lo > 0.0 && self.hi > self.lo && self.hi.is_finite()) {
            return Vec::new();
        }
        let max = hint.max_num_points();
        if matches!(hint.weight(), KeyPointWeight::Any) {
            let all = self.multiples(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0]);
            if all.len() <= max {
                return all;
            }
        }
        for mults in [&[1.0, 2.0, 5.0][..], &[1.0][..]] {
            let pts = self.multiples(mults);
            if pts.len() <= max.max(2) {
                return pts;
            }
        }
        // More decades than labels: every other one and so on.
        let pts = self.multiples(&[1.0]);
        let step = pts.len().div_ceil(max.max(1));
        pts.into_iter().step_by(step.max(1)).collect()
    }

    fn range(&self) -> Range<f64> {
        self.lo..self.hi
    }
}

/// The fields of one pair in `sapo eval --json` output that the figures use.
#[derive(Clone, Debug, PartialEq, Deserialize)]
pub struct EvalPair {
    /// `source->target`.
    pub name: String,
    /// MG after the planned forces (inches).
    pub mg: f64,
    /// RMSG after the planned forces (inches), if recorded.
    #[serde(default)]
    pub rmsg: Option<f64>,
    /// Chosen actuator indices, in the order they were chosen.
    pub actuators: Vec<usize>,
    /// Forces (lbf), one per entry of `actuators`, same order.
    #[serde(default)]
    pub forces: Vec<f64>,
    /// MG with no force (inches), if recorded.
    #[serde(default)]
    pub initial_mg: Option<f64>,
}

/// Means over the pairs of one evaluation.
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
pub struct EvalMean {
    /// Mean MG (inches).
    pub mg: f64,
    /// Mean RMSG (inches), if recorded.
    #[serde(default)]
    pub rmsg: Option<f64>,
}

/// The part of a `sapo eval --json` file the figures read; other fields are ignored.
#[derive(Clone, Debug, PartialEq, Deserialize)]
pub struct EvalFile {
    /// One entry per evaluated pair.
    pub pairs: Vec<EvalPair>,
    /// Means over the pairs, if recorded.
    #[serde(default)]
    pub mean: Option<EvalMean>,
    /// The MG specification of a spec-mode run (inches), if recorded.
    #[serde(default)]
    pub spec: Option<f64>,
}

impl EvalFile {
    /// Reads and checks an evaluation JSON file.
    pub fn read(path: &Path) -> Result<EvalFile, PlotError> {
        let text = std::fs::read_to_string(path).map_err(|source| PlotError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::parse(&text).map_err(|msg| PlotError::Parse {
            path: path.to_path_buf(),
            msg,
        })
    }

    /// Parses and checks the JSON text (see [`EvalFile::read`]).
    pub fn parse(text: &str) -> Result<EvalFile, String> {
        let file: EvalFile =
            serde_json::from_str(text).map_err(|e| format!("not a sapo eval JSON file: {e}"))?;
        for p in &file.pairs {
            if !p.mg.is_finite() || p.mg < 0.0 {
                return Err(format!("pair {}: mg {} is not a finite gap", p.name, p.mg));
            }
            if !p.forces.is_empty() && p.forces.len() != p.actuators.len() {
                return Err(format!(
                    "pair {}: {} forces for {} actuators",
                    p.name,
                    p.forces.len(),
                    p.actuators.len()
                ));
            }
            if p.forces.iter().any(|f| !f.is_finite()) {
                return Err(format!("pair {}: a force is not finite", p.name));
            }
        }
        Ok(file)
    }

    /// The mean MG and RMSG: the recorded `mean` if present, else computed over the pairs.
    pub fn mean(&self) -> Option<EvalMean> {
        if let Some(m) = self.mean {
            return Some(m);
        }
        if self.pairs.is_empty() {
            return None;
        }
        let k = self.pairs.len() as f64;
        let mg = self.pairs.iter().map(|p| p.mg).sum::<f64>() / k;
        let rmsg = self
            .pairs
            .iter()
            .map(|p| p.rmsg)
            .sum::<Option<f64>>()
            .map(|s| s / k);
        Some(EvalMean { mg, rmsg })
    }

    /// The pair called `name`.
    pub fn pair(&self, name: &str) -> Option<&EvalPair> {
        self.pairs.iter().find(|p| p.name == name)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_compact() {
        assert_eq!(fmt_tick(0.0), "0");
        assert_eq!(fmt_tick(0.0112), "0.0112");
        assert_eq!(fmt_tick(0.01), "0.01");
        assert_eq!(fmt_tick(1.5), "1.5");
        assert_eq!(fmt_tick(250.0), "250");
        assert_eq!(fmt_tick(-0.25), "-0.25");
        assert_eq!(fmt_tick(2e-6), "2.0e-6");
    }

    #[test]
    fn log_axis_labels_one_two_five() {
        let a = LogAxis {
            lo: 0.008,
            hi: 0.05,
        };
        assert_eq!(
            a.key_points(plotters::coord::ranged1d::BoldPoints(10)),
            vec![0.01, 0.02, 0.05]
        );
        let b = LogAxis { lo: 1e-6, hi: 10.0 };
        assert_eq!(
            b.key_points(plotters::coord::ranged1d::BoldPoints(10))
                .len(),
            8
        );
        assert_eq!(b.map(&1e-6, (0, 700)), 0);
        assert_eq!(b.map(&10.0, (0, 700)), 700);
        assert_eq!(b.map(&1e-2, (0, 700)), 400);
    }

    #[test]
    fn suffix_appends() {
        assert_eq!(
            with_suffix(Path::new("out/fig.v2"), "png"),
            PathBuf::from("out/fig.v2.png")
        );
    }

    #[test]
    fn eval_json_checks_force_count() {
        let bad = r#"{"pairs":[{"name":"a->b","mg":0.1,"actuators":[1,2],"forces":[3.0]}]}"#;
        assert!(EvalFile::parse(bad)
            .unwrap_err()
            .contains("1 forces for 2 actuators"));
        let ok = r#"{"pairs":[{"name":"a->b","mg":0.1,"rmsg":0.05,"actuators":[1],"forces":[3.0]},
                              {"name":"c->d","mg":0.3,"rmsg":0.07,"actuators":[],"forces":[]}],
                    "policy":"greedy"}"#;
        let f = EvalFile::parse(ok).unwrap();
        let m = f.mean().unwrap();
        assert!((m.mg - 0.2).abs() < 1e-12);
        assert!((m.rmsg.unwrap() - 0.06).abs() < 1e-12);
        assert_eq!(f.pair("c->d").map(|p| p.actuators.len()), Some(0));
    }
}
