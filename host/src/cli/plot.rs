//! `sapo plot ...`: the figures of the paper's section 4 from files the other subcommands write
//! (training logs, evaluation JSON). Every figure is written as `PREFIX.png` and `PREFIX.svg`;
//! the drawing itself lives in [`crate::plot`].

use crate::builtin::BuiltinConfig;
use crate::plot::counts::{self, CountSample, CountsFigure};
use crate::plot::curves::{self, CurvesFigure, Reference, Run, XAxis};
use crate::plot::section::{self, SectionFigure, SectionGeometry, SectionMethod};
use crate::plot::{EvalFile, Written};
use crate::{Error, Pair, Split};
use anyhow::Context;
use std::path::{Path, PathBuf};

/// Subcommands.
#[derive(clap::Subcommand, Debug)]
pub enum Command {
    /// Learning curves (figures 7, 8, 11, 12): mean MG and RMSG against episode, one line per
    /// run, baselines as dashed lines.
    Curves(CurvesArgs),
    /// Edge cross-section of one pair before and after control (figures 9, 13), one panel per
    /// method.
    Section(SectionArgs),
    /// Box plots of the number of actuators per MG spec (figure 14).
    Counts(CountsArgs),
    /// The planner's quality against cost: mean MG against LP solves per plan for every setting
    /// of `sapo bench planner --csv`, with greedy, uniform and exact as reference lines.
    Planner(PlannerArgs),
}

/// Options of `sapo plot planner`.
#[derive(clap::Args, Debug)]
pub struct PlannerArgs {
    /// The grid CSV that `sapo bench planner --csv` writes.
    #[arg(long, value_name = "FILE.csv")]
    pub csv: PathBuf,
    /// Figure title.
    #[arg(long)]
    pub title: Option<String>,
    /// Width in pixels.
    #[arg(long, default_value_t = 1200)]
    pub width: u32,
    /// Height in pixels.
    #[arg(long, default_value_t = 700)]
    pub height: u32,
    /// Output prefix: writes PREFIX.png and PREFIX.svg.
    #[arg(long, value_name = "PREFIX")]
    pub out: PathBuf,
}

/// Which split's curves to draw.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum SplitChoice {
    /// The training pairs.
    Train,
    /// The test pairs.
    Test,
    /// One figure each: `PREFIX-train` and `PREFIX-test`.
    Both,
}

/// The x axis of the learning curves.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum XChoice {
    /// Training episode.
    Episode,
    /// Wall-clock time (the `wall_s` column), for equal-time-budget comparisons.
    Wall,
}

/// `sapo plot curves`.
#[derive(clap::Args, Debug)]
#[command(after_help = "Each run is a training log CSV with the header \
episode,train_mg,train_rmsg,test_mg,test_rmsg,wall_s (empty cells = not measured).\n\
Example: sapo plot curves --run SAPO-RL=rl.csv --run SAPO-ReEs=rees.csv \
--reference greedy=0.011191:0.0069 --reference exact=0.008404 --split test --out fig12")]
pub struct CurvesArgs {
    /// A run: `LABEL=FILE.csv`, or `FILE.csv` (label = file stem). Repeat for several runs.
    #[arg(long = "run", required = true, value_name = "LABEL=FILE")]
    pub runs: Vec<String>,
    /// Which pairs' means to draw.
    #[arg(long, value_enum, default_value_t = SplitChoice::Both)]
    pub split: SplitChoice,
    /// A baseline line of the test pairs' figure: `LABEL=MG[:RMSG]` (inches) or
    /// `LABEL=EVAL.json` (its mean MG and RMSG), test-pair means (`sapo eval --split test`).
    #[arg(long = "reference", value_name = "LABEL=MG[:RMSG]|LABEL=FILE.json")]
    pub references: Vec<String>,
    /// A baseline line of the training pairs' figure, as `--reference` but of training-pair
    /// means (`sapo eval --split train`): a test mean is not drawn on the training figure.
    #[arg(
        long = "train-reference",
        value_name = "LABEL=MG[:RMSG]|LABEL=FILE.json"
    )]
    pub train_references: Vec<String>,
    /// X axis.
    #[arg(long, value_enum, default_value_t = XChoice::Episode)]
    pub x: XChoice,
    /// Logarithmic gap axis (for runs that start orders of magnitude apart, e.g. PPO).
    #[arg(long)]
    pub log_y: bool,
    /// Trailing moving-mean window in points (1 = raw values).
    #[arg(long, default_value_t = 1)]
    pub smooth: usize,
    /// Figure title (default names the split).
    #[arg(long)]
    pub title: Option<String>,
    /// Width in pixels.
    #[arg(long, default_value_t = 1200)]
    pub width: u32,
    /// Height in pixels.
    #[arg(long, default_value_t = 500)]
    pub height: u32,
    /// Output prefix: writes PREFIX.png and PREFIX.svg (PREFIX-train/-test with --split both).
    #[arg(long, value_name = "PREFIX")]
    pub out: PathBuf,
}

/// `sapo plot section`.
#[derive(clap::Args, Debug)]
#[command(
    after_help = "Each --eval file is written by `sapo eval --json` and must record, per pair, \
`name`, `mg`, `actuators` and `forces`. The pair's psi and the surrogate come from --data (a data \
set, with --pairs and --surrogate as in `sapo eval`) or, without it, from the built-in model with \
--model-seed; use the same source as the evaluation.\n\
Forces are drawn along the radial line through each station (an assumption: the data set gives no \
line of action), pointing the way the force moves the edge at its station.\n\
Example: sapo plot section --data ../shared/data/lutz2024 --pair DP54->DP48 \
--eval SAPO-RL=rl.json --eval greedy=greedy.json --out fig13"
)]
pub struct SectionArgs {
    /// Where the pairs and the surrogate come from, as in `sapo eval`.
    #[command(flatten)]
    pub data: crate::args::DataArgs,
    /// The pair `SOURCE->TARGET` (default: the first pair of the first --eval file).
    #[arg(long)]
    pub pair: Option<String>,
    /// A method: `LABEL=EVAL.json`, or `EVAL.json` (label = file stem). One panel each.
    #[arg(long = "eval", required = true, value_name = "LABEL=FILE")]
    pub evals: Vec<String>,
    /// Deviation exaggeration factor (default: a round factor drawing the largest initial
    /// node deviation at about 12 % of the radius).
    #[arg(long)]
    pub exaggerate: Option<f64>,
    /// Width in pixels (default 600 per panel, at least 800).
    #[arg(long)]
    pub width: Option<u32>,
    /// Height in pixels.
    #[arg(long, default_value_t = 1000)]
    pub height: u32,
    /// Output prefix: writes PREFIX.png and PREFIX.svg.
    #[arg(long, value_name = "PREFIX")]
    pub out: PathBuf,
}

/// `sapo plot counts`.
#[derive(clap::Args, Debug)]
#[command(
    after_help = "Input: spec-mode evaluation files, one per method and spec, given as \
METHOD@SPEC=FILE.json (the count of a pair is the length of its `actuators`); the @SPEC part may be \
left out when the file records a top-level `spec`. Or a CSV table with the header \
method,spec,pair,count[,reached]. Both may be mixed.\n\
Boxes span the quartiles, the bar is the median, the cross the mean; whiskers reach the most \
extreme counts within 1.5 IQR (Tukey), counts beyond are drawn as circles.\n\
Example: sapo plot counts --eval SAPO-RL@0.025=rl-0.025.json --eval greedy@0.025=g-0.025.json ... --out fig14"
)]
pub struct CountsArgs {
    /// A spec-mode evaluation: `METHOD@SPEC=FILE.json` (or `METHOD=FILE.json` if the file
    /// records its spec). Repeat per method and spec.
    #[arg(long = "eval", value_name = "METHOD@SPEC=FILE")]
    pub evals: Vec<String>,
    /// A CSV table `method,spec,pair,count[,reached]`. Repeatable.
    #[arg(long = "table", value_name = "FILE.csv")]
    pub tables: Vec<PathBuf>,
    /// Figure title.
    #[arg(long)]
    pub title: Option<String>,
    /// Width in pixels.
    #[arg(long, default_value_t = 1200)]
    pub width: u32,
    /// Height in pixels.
    #[arg(long, default_value_t = 550)]
    pub height: u32,
    /// Output prefix: writes PREFIX.png and PREFIX.svg.
    #[arg(long, value_name = "PREFIX")]
    pub out: PathBuf,
}

/// Runs the subcommand.
pub fn run(c: Command) -> anyhow::Result<()> {
    // The figure's folder is made and checked before any input is read.
    let out = match &c {
        Command::Curves(a) => &a.out,
        Command::Section(a) => &a.out,
        Command::Counts(a) => &a.out,
        Command::Planner(a) => &a.out,
    };
    crate::output::check_output(&crate::plot::with_suffix(out, "png"), "--out")?;
    let written = match c {
        Command::Curves(a) => run_curves(a)?,
        Command::Section(a) => vec![run_section(a)?],
        Command::Counts(a) => vec![run_counts(a)?],
        Command::Planner(a) => {
            let mut fig = crate::plot::planner::FrontFigure::read_csv(&a.csv, a.title)?;
            fig.size = (a.width, a.height);
            vec![crate::plot::planner::plot_front(&fig, &a.out)?]
        }
    };
    for w in written {
        println!("wrote {} and {}", w.png.display(), w.svg.display());
    }
    Ok(())
}

fn bad_input(msg: String) -> anyhow::Error {
    Error::input(msg)
}

/// Splits `LABEL=VALUE`; a bare `VALUE` gets the label of its file stem.
fn label_and_value(arg: &str) -> (String, String) {
    match arg.split_once('=') {
        Some((l, v)) if !l.is_empty() => (l.to_string(), v.to_string()),
        _ => {
            let stem = Path::new(arg)
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| arg.to_string());
            (stem, arg.to_string())
        }
    }
}

/// `LABEL=MG[:RMSG]` or `LABEL=FILE.json`.
fn parse_reference(arg: &str) -> anyhow::Result<Reference> {
    let Some((label, value)) = arg
        .split_once('=')
        .filter(|(l, v)| !l.is_empty() && !v.is_empty())
    else {
        return Err(bad_input(format!(
            "--reference `{arg}`: expected LABEL=MG[:RMSG] or LABEL=FILE.json"
        )));
    };
    let (mg_s, rmsg_s) = match value.split_once(':') {
        Some((a, b)) => (a, Some(b)),
        None => (value, None),
    };
    if let Ok(mg) = mg_s.parse::<f64>() {
        let rmsg = match rmsg_s {
            Some(s) => Some(s.parse::<f64>().map_err(|_| {
                bad_input(format!("--reference `{arg}`: RMSG `{s}` is not a number"))
            })?),
            None => None,
        };
        return Ok(Reference {
            label: label.to_string(),
            mg,
            rmsg,
        });
    }
    let eval = EvalFile::read(Path::new(value))?;
    Reference::from_eval(label, &eval)
        .ok_or_else(|| bad_input(format!("--reference {value}: no pairs and no mean")))
}

fn run_curves(a: CurvesArgs) -> anyhow::Result<Vec<Written>> {
    let mut out = Vec::new();
    for (fig, prefix) in curves_figures(&a)? {
        out.push(curves::plot_curves(&fig, &prefix)?);
    }
    Ok(out)
}

/// The figures of `sapo plot curves` and their output prefixes: one per split, each with the
/// references of its own split and, with `--split both`, a title naming its split.
pub fn curves_figures(a: &CurvesArgs) -> anyhow::Result<Vec<(CurvesFigure, PathBuf)>> {
    let mut runs = Vec::new();
    for r in &a.runs {
        let (label, file) = label_and_value(r);
        runs.push(Run::read_csv(&label, Path::new(&file))?);
    }
    let parse = |refs: &[String]| {
        refs.iter()
            .map(|r| parse_reference(r))
            .collect::<anyhow::Result<Vec<_>>>()
    };
    let (test_refs, train_refs) = (parse(&a.references)?, parse(&a.train_references)?);
    let splits: Vec<(Split, PathBuf)> = match a.split {
        SplitChoice::Train => vec![(Split::Train, a.out.clone())],
        SplitChoice::Test => vec![(Split::Test, a.out.clone())],
        SplitChoice::Both => vec![
            (Split::Train, suffixed(&a.out, "-train")),
            (Split::Test, suffixed(&a.out, "-test")),
        ],
    };
    if a.split == SplitChoice::Train && !a.references.is_empty() {
        return Err(bad_input(
            "--reference draws test-pair means; the training figure takes --train-reference".into(),
        ));
    }
    if a.split == SplitChoice::Test && !a.train_references.is_empty() {
        return Err(bad_input(
            "--train-reference applies to the training figure (--split train or both)".into(),
        ));
    }
    let mut out = Vec::new();
    for (split, prefix) in splits {
        let refs = match split {
            Split::Train => train_refs.clone(),
            Split::Test => test_refs.clone(),
        };
        let mut fig = CurvesFigure::new(runs.clone(), refs, split);
        fig.x = match a.x {
            XChoice::Episode => XAxis::Episode,
            XChoice::Wall => XAxis::Wall,
        };
        fig.log_y = a.log_y;
        fig.smooth = a.smooth;
        // One title for two files would not say which split each one shows.
        fig.title = match (&a.title, a.split) {
            (Some(t), SplitChoice::Both) => Some(format!(
                "{t} ({} pairs)",
                match split {
                    Split::Train => "training",
                    Split::Test => "test",
                }
            )),
            (t, _) => t.clone(),
        };
        fig.width = a.width;
        fig.height = a.height;
        out.push((fig, prefix));
    }
    Ok(out)
}

/// `prefix` with `tail` appended to its last component.
fn suffixed(prefix: &Path, tail: &str) -> PathBuf {
    let mut s = prefix.as_os_str().to_owned();
    s.push(tail);
    PathBuf::from(s)
}

fn run_section(a: SectionArgs) -> anyhow::Result<Written> {
    let mut evals = Vec::new();
    for e in &a.evals {
        let (label, file) = label_and_value(e);
        evals.push((label, EvalFile::read(Path::new(&file))?, file));
    }
    let pair_name = match &a.pair {
        Some(p) => p.clone(),
        None => evals
            .first()
            .and_then(|e| e.1.pairs.first())
            .map(|p| p.name.clone())
            .ok_or_else(|| bad_input("the first --eval file has no pairs".into()))?,
    };
    // The training pool too: a pair named SOURCE->TARGET may join any two of its shapes.
    let instance = a.data.load_for_training()?;
    let geometry = match &a.data.data {
        Some(dir) => SectionGeometry::lutz(dir)?,
        None => {
            let cfg = BuiltinConfig {
                seed: a.data.model_seed,
                ..BuiltinConfig::default()
            };
            SectionGeometry::builtin(&cfg).context("building the built-in model")?
        }
    };
    let pair = find_pair(&instance, &pair_name)?;
    let mut methods = Vec::new();
    for (label, eval, file) in &evals {
        let p = eval
            .pair(&pair_name)
            .ok_or_else(|| bad_input(format!("{file}: no pair {pair_name}")))?;
        methods.push(SectionMethod::from_eval(label, p));
    }
    let mut fig = SectionFigure::new(geometry, instance.surrogate, pair, methods);
    fig.exaggeration = a.exaggerate;
    if let Some(w) = a.width {
        fig.width = w;
    }
    fig.height = a.height;
    Ok(section::plot_section(&fig, &a.out)?)
}

/// The pair `SOURCE->TARGET`: from the instance's pairs, or built from its two shapes.
fn find_pair(instance: &crate::Instance, name: &str) -> anyhow::Result<Pair> {
    if let Some(p) = instance.pairs.iter().find(|p| p.name == name) {
        return Ok(p.clone());
    }
    let (s, t) = name
        .split_once("->")
        .ok_or_else(|| bad_input(format!("pair `{name}` is not of the form SOURCE->TARGET")))?;
    let shape = |n: &str| {
        instance
            .shapes
            .iter()
            .find(|x| x.name == n)
            .ok_or_else(|| bad_input(format!("pair {name}: no shape {n} in this data set")))
    };
    let (s, t) = (shape(s)?, shape(t)?);
    let split = if s.split == Split::Train && t.split == Split::Train {
        Split::Train
    } else {
        Split::Test
    };
    Ok(Pair::from_shapes(s, t, split))
}

fn run_counts(a: CountsArgs) -> anyhow::Result<Written> {
    let mut samples: Vec<CountSample> = Vec::new();
    for e in &a.evals {
        let (head, file) = e
            .split_once('=')
            .filter(|(h, f)| !h.is_empty() && !f.is_empty())
            .ok_or_else(|| bad_input(format!("--eval `{e}`: expected METHOD@SPEC=FILE.json")))?;
        let eval = EvalFile::read(Path::new(file))?;
        let (method, spec) = match head.rsplit_once('@') {
            Some((m, s)) => {
                let spec = s
                    .parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite() && *v > 0.0)
                    .ok_or_else(|| {
                        bad_input(format!("--eval `{e}`: spec `{s}` is not a positive number"))
                    })?;
                (m, spec)
            }
            None => (
                head,
                eval.spec.ok_or_else(|| {
                    bad_input(format!(
                        "--eval `{e}`: {file} records no spec; write METHOD@SPEC={file}"
                    ))
                })?,
            ),
        };
        if eval.pairs.is_empty() {
            return Err(bad_input(format!("{file}: no pairs")));
        }
        samples.extend(counts::samples_from_eval(method, spec, &eval));
    }
    for t in &a.tables {
        samples.extend(counts::read_table(t)?);
    }
    if samples.is_empty() {
        return Err(bad_input("give at least one --eval or --table".into()));
    }
    let mut fig = CountsFigure::new(samples);
    fig.title = a.title;
    fig.width = a.width;
    fig.height = a.height;
    Ok(counts::plot_counts(&fig, &a.out)?)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// The `plot curves` options for a one-run log written to a temporary file.
    fn curves_args(tag: &str, split: SplitChoice) -> CurvesArgs {
        let dir = std::env::temp_dir().join(format!("sapo-plot-{tag}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let csv = dir.join("run.csv");
        std::fs::write(
            &csv,
            "episode,train_mg,train_rmsg,test_mg,test_rmsg,wall_s\n0,0.02,0.01,0.03,0.02,1\n10,0.015,0.008,0.02,0.01,200\n",
        )
        .unwrap();
        CurvesArgs {
            runs: vec![format!("rl={}", csv.display())],
            split,
            references: vec!["greedy=0.011".into()],
            train_references: Vec::new(),
            x: XChoice::Wall,
            log_y: false,
            smooth: 1,
            title: Some("Budget".into()),
            width: 800,
            height: 400,
            out: dir.join("curves"),
        }
    }

    #[test]
    fn each_split_has_its_title_and_its_own_references() {
        // On main both files had the title "Budget" and the train panel drew the test means.
        let mut a = curves_args("both", SplitChoice::Both);
        a.train_references = vec!["greedy=0.013".into()];
        let figs = curves_figures(&a).unwrap();
        let (train, test) = (&figs[0].0, &figs[1].0);
        assert_eq!(train.title.as_deref(), Some("Budget (training pairs)"));
        assert_eq!(test.title.as_deref(), Some("Budget (test pairs)"));
        assert_eq!(
            train.references.iter().map(|r| r.mg).collect::<Vec<_>>(),
            [0.013]
        );
        assert_eq!(
            test.references.iter().map(|r| r.mg).collect::<Vec<_>>(),
            [0.011]
        );
        // Test means on the training figure alone are refused, not drawn.
        let a = curves_args("train", SplitChoice::Train);
        assert!(curves_figures(&a).is_err());
        // The time axis names its clock.
        let mut fig = curves_figures(&curves_args("test", SplitChoice::Test))
            .unwrap()
            .remove(0)
            .0;
        fig.clock = "CPU";
        let prefix = std::env::temp_dir().join(format!("sapo-plot-cpu-{}", std::process::id()));
        let w = curves::plot_curves(&fig, &prefix).unwrap();
        let svg = std::fs::read_to_string(&w.svg).unwrap();
        assert!(svg.contains("training CPU time (min)"), "no CPU label");
        assert!(!svg.contains("wall-clock"));
    }

    #[test]
    fn references_parse() {
        let r = parse_reference("greedy=0.011191:0.0069").unwrap();
        assert_eq!(
            (r.label.as_str(), r.mg, r.rmsg),
            ("greedy", 0.011191, Some(0.0069))
        );
        let r = parse_reference("exact=0.008404").unwrap();
        assert_eq!(r.rmsg, None);
        assert!(parse_reference("=0.1").is_err());
        assert!(parse_reference("greedy=0.1:x").is_err());
    }

    #[test]
    fn labels_default_to_stems() {
        assert_eq!(
            label_and_value("runs/rl.csv"),
            ("rl".to_string(), "runs/rl.csv".to_string())
        );
        assert_eq!(
            label_and_value("SAPO-RL=a.csv"),
            ("SAPO-RL".to_string(), "a.csv".to_string())
        );
        assert_eq!(
            suffixed(Path::new("out/fig"), "-test"),
            PathBuf::from("out/fig-test")
        );
    }
}
