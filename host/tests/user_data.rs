//! A user's own fuselage (issue 13, item 4): a data set built in a temporary folder with
//! another node count (the real ring sub-sampled to every other node: 89 nodes, n = 178), its
//! own surrogate file, new shapes made outside any data set (training shapes plus a smooth
//! deviation, never a test shape), and a pairs file elsewhere whose cells are absolute, relative
//! to the pairs file and relative to the data set's `shapes/`. On 0c08c59 every case below
//! failed: the loader was fixed at 177 nodes, `--surrogate` did not exist, absolute and
//! pairs-relative cells were refused, and one bad `.npy` anywhere in `shapes/` broke every
//! command.
#![allow(clippy::unwrap_used)]

mod common;

use sapo::data::npy;
use serde_json::Value;
use std::path::{Path, PathBuf};

use common::run_sapo as sapo;

/// A temporary folder, removed on drop.
struct Tmp(PathBuf);

impl Drop for Tmp {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Every other line's cells `keep(col)` of a numeric CSV.
fn keep_columns(src: &Path, dst: &Path, keep: impl Fn(usize) -> bool) {
    let text = std::fs::read_to_string(src).unwrap();
    let out: Vec<String> = text
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            l.split(',')
                .enumerate()
                .filter(|(c, _)| keep(*c))
                .map(|(_, v)| v.trim())
                .collect::<Vec<_>>()
                .join(",")
        })
        .collect();
    std::fs::write(dst, out.join("\n") + "\n").unwrap();
}

/// Node `i` of the 177 is kept.
fn kept(i: usize) -> bool {
    i.is_multiple_of(2)
}

/// The sub-sampled coordinates of a real shape file, plus `a cos(k theta)` radially.
fn ring_shape(src: &Path, a: f64, k: f64) -> Vec<f64> {
    let c = npy::read_f64_matrix(src, 177, 2).unwrap();
    let mut out = Vec::new();
    for (_, p) in c.chunks_exact(2).enumerate().filter(|(i, _)| kept(*i)) {
        let (y, z) = (p[0], p[1]);
        let r = y.hypot(z);
        let d = a * (k * z.atan2(y)).cos();
        out.extend([y + d * y / r, z + d * z / r]);
    }
    out
}

/// Max |source - target| over the nodes' components: the initial max gap of a pair.
fn initial_mg(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()))
}

/// The sub-sampled data set: fea/ (columns of the kept nodes), shapes/train (four training
/// shapes), shapes/test (one more, and a corrupt file no pair of ours uses).
fn build(real: &Path, root: &Path) {
    for d in ["fea", "shapes/train", "shapes/test", "mine"] {
        std::fs::create_dir_all(root.join(d)).unwrap();
    }
    for f in ["X_train.csv", "X_test.csv"] {
        std::fs::copy(real.join("fea").join(f), root.join("fea").join(f)).unwrap();
    }
    for f in ["y_train.csv", "y_test.csv"] {
        keep_columns(&real.join("fea").join(f), &root.join("fea").join(f), |c| {
            kept(c / 2)
        });
    }
    let train = real.join("shapes/train");
    for (name, src, a, k) in [
        ("R08", "SolutionInputDP08.npy", 0.0, 1.0),
        ("R37", "SolutionInputDP37.npy", 0.0, 1.0),
        ("R12", "SolutionInputDP12.npy", 0.0, 1.0),
        ("R09", "SolutionInputDP09.npy", 0.0, 1.0),
    ] {
        let c = ring_shape(&train.join(src), a, k);
        npy::write_f64_matrix(&root.join(format!("shapes/train/{name}.npy")), 89, 2, &c).unwrap();
    }
    let c = ring_shape(&train.join("SolutionInputDP11.npy"), 0.03, 2.0);
    npy::write_f64_matrix(&root.join("shapes/test/T11.npy"), 89, 2, &c).unwrap();
    std::fs::write(root.join("shapes/test/Broken.npy"), b"not a numpy file").unwrap();
    std::fs::write(
        root.join("pairs.csv"),
        "split,source,target\ntrain,train/R08.npy,train/R37.npy\ntest,test/T11.npy,test/Broken.npy\n",
    )
    .unwrap();
}

fn mean_mg(json: &Path) -> (f64, f64, usize) {
    let v: Value = serde_json::from_str(&std::fs::read_to_string(json).unwrap()).unwrap();
    (
        v["mean"]["mg"].as_f64().unwrap(),
        v["mean"]["initial_mg"].as_f64().unwrap(),
        v["pairs"].as_array().unwrap().len(),
    )
}

#[test]
fn a_sub_sampled_ring_with_its_own_surrogate_and_shapes() {
    let Some(real) = common::data_dir() else {
        return;
    };
    let tmp = Tmp(std::env::temp_dir().join(format!("sapo-user-data-{}", std::process::id())));
    let root = tmp.0.clone();
    build(&real, &root);
    let s = |p: &Path| p.display().to_string();

    // Two new shapes outside the data set, made from training shapes.
    let a = ring_shape(&real.join("shapes/train/SolutionInputDP05.npy"), 0.05, 3.0);
    let b = ring_shape(&real.join("shapes/train/SolutionInputDP00.npy"), 0.04, 2.0);
    npy::write_f64_matrix(&root.join("mine/a.npy"), 89, 2, &a).unwrap();
    let abs_b = root.join("elsewhere_b.npy");
    npy::write_f64_matrix(&abs_b, 89, 2, &b).unwrap();
    // Cells: relative to the pairs file, absolute, and relative to the data set's shapes/.
    let pairs = root.join("mine/pairs.csv");
    std::fs::write(
        &pairs,
        format!(
            "split,source,target\ntest,a.npy,{b}\ntest,{b},a.npy\ntest,test/T11.npy,a.npy\n",
            b = s(&abs_b)
        ),
    )
    .unwrap();

    // The surrogate file that `surrogate fit --out` writes, versioned with the fingerprint.
    let u = root.join("u.json");
    let (code, out, err) = sapo(&["surrogate", "fit", "--data", &s(&root), "--out", &s(&u)]);
    assert_eq!(code, 0, "{out}\n{err}");
    assert!(out.contains("U is 178 x 18"), "{out}");
    let file: Value = serde_json::from_str(&std::fs::read_to_string(&u).unwrap()).unwrap();
    assert_eq!(file["format"], "sapo-surrogate/1");
    assert_eq!(file["n"], 178);
    assert_eq!(file["plant"].as_str().unwrap().len(), 16);

    // Greedy at M = 5 on our pairs, U fitted from fea/ ...
    let fitted = root.join("fitted.json");
    let eval = |extra: &[&str], json: &Path| {
        let mut args = vec![
            "eval",
            "--data",
            &s(&root),
            "--pairs",
            &s(&pairs),
            "--policy",
            "greedy",
            "-M",
            "5",
            "--quiet",
        ]
        .into_iter()
        .map(String::from)
        .collect::<Vec<_>>();
        args.extend(extra.iter().map(|x| x.to_string()));
        args.extend(["--json".into(), s(json)]);
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        sapo(&args)
    };
    let (code, out, err) = eval(&[], &fitted);
    assert_eq!(code, 0, "{out}\n{err}");
    let (mg, init, k) = mean_mg(&fitted);
    assert_eq!(k, 3);
    let t11 = npy::read_f64_matrix(&root.join("shapes/test/T11.npy"), 89, 2).unwrap();
    let want_init = (initial_mg(&a, &b) + initial_mg(&b, &a) + initial_mg(&t11, &a)) / 3.0;
    assert!((init - want_init).abs() < 1e-12, "{init} vs {want_init}");
    assert!(mg < 0.5 * init, "greedy M = 5: MG {mg} vs initial {init}");

    // ... and from the surrogate file alone (fea/ removed): the same figures.
    std::fs::remove_dir_all(root.join("fea")).unwrap();
    let from_file = root.join("from_file.json");
    let (code, out, err) = eval(&["--surrogate", &s(&u)], &from_file);
    assert_eq!(code, 0, "{out}\n{err}");
    assert_eq!(mean_mg(&from_file), (mg, init, 3));
    let prov: Value = serde_json::from_str(&std::fs::read_to_string(&from_file).unwrap()).unwrap();
    assert_eq!(prov["provenance"]["surrogate"], s(&u));

    // The corrupt shape in shapes/test did not stop the runs above; the data set's own pairs
    // file uses it, and that run is refused naming it.
    let (code, _, err) = sapo(&[
        "eval",
        "--data",
        &s(&root),
        "--surrogate",
        &s(&u),
        "--policy",
        "greedy",
        "-M",
        "5",
        "--quiet",
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("Broken.npy") && err.contains("bad magic"),
        "{err}"
    );

    // A surrogate file edited by hand, of another format, or of the wrong size is refused.
    let text = std::fs::read_to_string(&u).unwrap();
    let mut edited: Value = serde_json::from_str(&text).unwrap();
    edited["u"][7] = Value::from(edited["u"][7].as_f64().unwrap() * 1.5);
    let bad = root.join("bad.json");
    for (content, needle) in [
        (edited.to_string(), "fingerprint"),
        (
            text.replace("sapo-surrogate/1", "sapo-surrogate/9"),
            "format `sapo-surrogate/9`",
        ),
        (
            serde_json::to_string(&serde_json::json!({"n": 178, "m": 18})).unwrap(),
            "no `format` tag",
        ),
    ] {
        std::fs::write(&bad, content).unwrap();
        let (code, _, err) = eval(&["--surrogate", &s(&bad)], &root.join("x.json"));
        assert_eq!(code, 2, "{err}");
        assert!(
            err.contains("bad.json") && err.contains(needle),
            "{needle}: {err}"
        );
    }
}

#[test]
fn sizes_beyond_the_core_are_refused_by_name() {
    let tmp = Tmp(std::env::temp_dir().join(format!("sapo-user-big-{}", std::process::id())));
    let root = tmp.0.clone();
    std::fs::create_dir_all(root.join("fea")).unwrap();
    // 19 actuators (M_MAX is 18) and 257 nodes (N_MAX = 512 components): 20 runs of each.
    let row = |cols: usize, r: usize| {
        (0..cols)
            .map(|c| if c == r % cols { "1" } else { "0" })
            .collect::<Vec<_>>()
            .join(",")
    };
    let table = |cols: usize| (0..20).map(|r| row(cols, r)).collect::<Vec<_>>().join("\n") + "\n";
    let write = |m: usize, n: usize| {
        for split in ["train", "test"] {
            std::fs::write(root.join(format!("fea/X_{split}.csv")), table(m)).unwrap();
            std::fs::write(root.join(format!("fea/y_{split}.csv")), table(n)).unwrap();
        }
    };
    let root_s = root.display().to_string();
    write(19, 20);
    let (code, _, err) = sapo(&["surrogate", "fit", "--data", &root_s]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("X_train.csv: actuators 19"), "{err}");
    write(18, 514);
    let (code, _, err) = sapo(&["surrogate", "fit", "--data", &root_s]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("y_train.csv: nodes 257"), "{err}");
    write(18, 21);
    let (code, _, err) = sapo(&["surrogate", "fit", "--data", &root_s]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("displacement columns 21"), "{err}");
}

/// `sapo eval ... --policy greedy -M 5 --quiet --json FILE` with `extra`; `(code, stderr,
/// mean MG)`.
fn eval_greedy(extra: &[&str], json: &Path) -> (i32, String, Option<f64>) {
    let mut args = vec!["eval", "--policy", "greedy", "-M", "5", "--quiet"];
    args.extend(extra);
    let j = json.display().to_string();
    args.extend(["--json", &j]);
    let (code, _, err) = sapo(&args);
    let mg = (code == 0).then(|| mean_mg(json).0);
    (code, err, mg)
}

/// Issue 24 item 8: any shape file that exists is a pair's end, the data set's nominal
/// `shapes/SolutionInputUndeformed.npy` included (by its path relative to `shapes/` and by
/// absolute path), with the split taken from the pairs file. Before, both were refused ("not
/// a shape file of shapes/train or shapes/test", exit 2).
#[test]
fn a_pairs_file_with_the_nominal_shape_evaluates() {
    let Some(real) = common::data_dir() else {
        return;
    };
    let tmp = Tmp(std::env::temp_dir().join(format!("sapo-user-nominal-{}", std::process::id())));
    std::fs::create_dir_all(&tmp.0).unwrap();
    let real_s = real.display().to_string();
    let nominal = "SolutionInputUndeformed.npy";
    let abs = real.join("shapes").join(nominal).display().to_string();
    let mut mgs = Vec::new();
    for (name, body) in [
        (
            "rel.csv",
            format!("test,{nominal},test/SolutionInputDP41.npy"),
        ),
        (
            "abs.csv",
            format!("train,{abs},train/SolutionInputDP08.npy"),
        ),
    ] {
        let pairs = tmp.0.join(name);
        std::fs::write(&pairs, format!("split,source,target\n{body}\n")).unwrap();
        let p = pairs.display().to_string();
        let (code, err, mg) = eval_greedy(
            &["--data", &real_s, "--pairs", &p, "--split", "all"],
            &tmp.0.join("o.json"),
        );
        assert_eq!(code, 0, "{name}: {err}");
        mgs.push(mg.unwrap());
    }
    // A real gap (nominal to a deformed shape), closed by greedy to a small residual.
    assert!(mgs.iter().all(|&g| g > 0.0 && g < 0.1), "{mgs:?}");
    // Issue 25: `plot section` draws a user's own pairs (the shared --pairs / --surrogate;
    // before, `--pairs` was an unexpected argument, exit 2).
    let p = tmp.0.join("abs.csv").display().to_string();
    let j = tmp.0.join("o.json").display().to_string();
    let fig = tmp.0.join("figs/section");
    let f = fig.display().to_string();
    let (code, out, err) = sapo(&[
        "plot", "section", "--data", &real_s, "--pairs", &p, "--eval", &j, "--out", &f,
    ]);
    assert_eq!(code, 0, "{out}{err}");
    assert!(fig.with_extension("png").is_file(), "{out}");
}

#[test]
fn pair_cells_absolute_and_beside_the_pairs_file_on_the_real_set() {
    let Some(real) = common::data_dir() else {
        return;
    };
    let tmp = Tmp(std::env::temp_dir().join(format!("sapo-user-cells-{}", std::process::id())));
    std::fs::create_dir_all(&tmp.0).unwrap();
    let real_s = real.display().to_string();
    // The data set's own first test pair, named three ways: relative to shapes/ (as today),
    // absolute, and relative to a copy of the file beside the pairs file.
    let (src, tgt) = ("test/SolutionInputDP41.npy", "test/SolutionInputDP42.npy");
    std::fs::copy(real.join("shapes").join(tgt), tmp.0.join("DP42.npy")).unwrap();
    let abs = real.join("shapes").join(src).display().to_string();
    let mut mgs = Vec::new();
    for (name, body) in [
        ("rel.csv", format!("test,{src},{tgt}")),
        ("abs.csv", format!("test,{abs},{tgt}")),
        ("beside.csv", format!("test,{abs},DP42.npy")),
    ] {
        let pairs = tmp.0.join(name);
        std::fs::write(&pairs, format!("split,source,target\n{body}\n")).unwrap();
        let p = pairs.display().to_string();
        let (code, err, mg) =
            eval_greedy(&["--data", &real_s, "--pairs", &p], &tmp.0.join("o.json"));
        assert_eq!(code, 0, "{name}: {err}");
        mgs.push(mg.unwrap());
    }
    assert!(mgs[0] > 0.0 && mgs[0] < 0.1, "{mgs:?}");
    assert_eq!(mgs[0], mgs[1]);
    assert_eq!(mgs[0], mgs[2]);
}

#[test]
fn a_surrogate_file_replaces_the_fit_on_the_real_set() {
    let Some(real) = common::data_dir() else {
        return;
    };
    let tmp = Tmp(std::env::temp_dir().join(format!("sapo-user-surr-{}", std::process::id())));
    std::fs::create_dir_all(&tmp.0).unwrap();
    let real_s = real.display().to_string();
    let u = tmp.0.join("u.json").display().to_string();
    let (code, out, err) = sapo(&["surrogate", "fit", "--data", &real_s, "--out", &u]);
    assert_eq!(code, 0, "{out}\n{err}");
    let (code, err, fitted) = eval_greedy(&["--data", &real_s], &tmp.0.join("a.json"));
    assert_eq!(code, 0, "{err}");
    let (code, err, from_file) = eval_greedy(
        &["--data", &real_s, "--surrogate", &u],
        &tmp.0.join("b.json"),
    );
    assert_eq!(code, 0, "{err}");
    // The file holds U exactly (JSON round trip of f64): the same figures to the bit.
    assert_eq!(fitted, from_file);
    assert!(fitted.unwrap() < 0.05, "{fitted:?}");
    // A magnitude no fit gives (|U| beyond the length limit) is refused naming file and value
    // (the fit's inputs are limited the same way, data_errors.rs).
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&u).unwrap()).unwrap();
    v["u"][5] = serde_json::json!(1e300);
    let bad = tmp.0.join("bad.json");
    std::fs::write(&bad, v.to_string()).unwrap();
    let (code, err, _) = eval_greedy(
        &["--data", &real_s, "--surrogate", bad.to_str().unwrap()],
        &tmp.0.join("c.json"),
    );
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("bad.json") && err.contains("u[5]") && err.contains("1e300"),
        "{err}"
    );
}

#[test]
fn a_bad_shape_file_breaks_only_the_pairs_that_use_it() {
    let Some(real) = common::data_dir() else {
        return;
    };
    // The real set with one corrupt extra file in shapes/test (links to the real files).
    let tmp = Tmp(std::env::temp_dir().join(format!("sapo-user-lazy-{}", std::process::id())));
    let root = &tmp.0;
    for d in ["shapes/train", "shapes/test"] {
        std::fs::create_dir_all(root.join(d)).unwrap();
        for e in std::fs::read_dir(real.join(d)).unwrap() {
            let p = e.unwrap().path();
            std::os::unix::fs::symlink(&p, root.join(d).join(p.file_name().unwrap())).unwrap();
        }
    }
    std::os::unix::fs::symlink(real.join("fea"), root.join("fea")).unwrap();
    std::fs::copy(real.join("pairs.csv"), root.join("pairs.csv")).unwrap();
    std::fs::write(root.join("shapes/test/SolutionInputDP99.npy"), b"garbage").unwrap();
    let root_s = root.display().to_string();
    let (code, err, mg) = eval_greedy(&["--data", &root_s], &root.join("a.json"));
    assert_eq!(code, 0, "{err}");
    let (code, err, want) = eval_greedy(
        &["--data", &real.display().to_string()],
        &root.join("b.json"),
    );
    assert_eq!(code, 0, "{err}");
    assert_eq!(mg, want);
    // A pairs file that uses it is refused, naming the file.
    let pairs = root.join("p.csv");
    std::fs::write(
        &pairs,
        "split,source,target\ntest,test/SolutionInputDP41.npy,test/SolutionInputDP99.npy\n",
    )
    .unwrap();
    let p = pairs.display().to_string();
    let (code, err, _) = eval_greedy(&["--data", &root_s, "--pairs", &p], &root.join("c.json"));
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("SolutionInputDP99.npy") && err.contains("bad magic"),
        "{err}"
    );
}

/// Issue 25: a surrogate file whose bounds leave no usable force range (`[0, 5e-324]`: a
/// subnormal, 0 in the controller's f32; `[0, 1e-9]`) passed validation and then failed inside
/// the LP. It is refused on reading, naming the file and the actuator.
#[test]
fn a_surrogate_without_a_usable_force_range_is_refused_by_name() {
    let Some(real) = common::data_dir() else {
        return;
    };
    let tmp = Tmp(std::env::temp_dir().join(format!("sapo-user-bounds-{}", std::process::id())));
    std::fs::create_dir_all(&tmp.0).unwrap();
    let mut s = sapo::data::load_dataset(&real, None).unwrap().surrogate;
    let real_s = real.display().to_string();
    let path = tmp.0.join("s.json");
    sapo::data::surrogate_file::write(&path, &s, None).unwrap();
    assert!(sapo::data::surrogate_file::read(&path).is_ok());
    for (hi, needle) in [(5e-324, "subnormal"), (1e-9, "force range below 1e-6")] {
        s.lo[3] = 0.0;
        s.hi[3] = hi;
        sapo::data::surrogate_file::write(&path, &s, None).unwrap();
        let e = sapo::data::surrogate_file::read(&path)
            .unwrap_err()
            .to_string();
        assert!(e.contains(&path.display().to_string()), "{e}");
        assert!(e.contains("actuator 3") && e.contains(needle), "{e}");
        // And the CLI says so with exit code 2, before any plan.
        let p = path.display().to_string();
        let (code, _, err) = sapo(&[
            "eval",
            "--data",
            &real_s,
            "--surrogate",
            &p,
            "--policy",
            "greedy",
            "-M",
            "3",
            "--quiet",
        ]);
        assert_eq!(code, 2, "{err}");
        assert!(err.contains("actuator 3"), "{err}");
    }
}
