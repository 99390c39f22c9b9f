//! Every sweep in config/sweeps/ runs at tiny sizes (one seed, a handful of episodes and steps),
//! so the experiment files never rot; a second run redoes nothing; `offcomm report` tabulates
//! every dataset and method with the paper's numbers.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use crate::support::*;

const LIMIT: Duration = Duration::from_secs(400);

const TINY: &[&str] = &[
    "collect.episodes=8",
    "actors.count=1",
    "learner.steps=4",
    "learner.eval_every=2",
    "learner.checkpoint_every=2",
    "learner.batch_size=4",
    "learner.critic_hidden=16",
    "learner.rnn_hidden=8",
    "learner.comm_hidden=8",
    "eval.episodes=2",
];

fn offcomm(cwd: &Path, args: &[String]) -> std::process::Output {
    let mut cmd = Command::new(BIN);
    cmd.current_dir(cwd).args(args).stdin(Stdio::null()).stdout(Stdio::piped()).stderr(Stdio::piped());
    wait_output(cmd.spawn().unwrap(), LIMIT)
}

fn sweeps() -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("config").join("sweeps");
    let mut all: Vec<PathBuf> = std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().path()).collect();
    all.retain(|p| p.extension().is_some_and(|x| x == "toml"));
    all.sort();
    all
}

#[test]
fn every_sweep_runs_tiny_resumes_and_reports() {
    let all = sweeps();
    assert!(all.len() >= 4, "{all:?}");
    for file in all {
        if std::fs::read_to_string(&file).unwrap().contains("[grid]") {
            grid_runs_tiny_resumes_and_reports(&file);
            continue;
        }
        // The working directory is a temporary folder: prepare runs (the medium policy) write
        // their runs/ there, where the medium configs look for it.
        let cwd = tempfile::tempdir().unwrap();
        let out = cwd.path().join("sweep");
        let mut args =
            vec!["sweep".to_string(), file.display().to_string(), "--out".into(), out.display().to_string()];
        args.extend(["--seeds".to_string(), "1".into()]);
        for kv in TINY {
            args.extend(["--set".to_string(), kv.to_string(), "--prepare-set".into(), kv.to_string()]);
        }
        let first = offcomm(cwd.path(), &args);
        assert_success(&first);
        let text = std::fs::read_to_string(&file).unwrap();
        let methods = text.matches("[[sweep.methods]]").count();
        let datasets = text.matches("[[sweep.datasets]]").count();
        let done = walk(&out).into_iter().filter(|p| p.ends_with("done")).count();
        assert_eq!(done, methods * datasets, "{}: one finished run per dataset and method", file.display());
        let again = offcomm(cwd.path(), &args);
        assert_success(&again);
        let log = String::from_utf8_lossy(&again.stderr);
        assert!(log.contains(&format!("({done} done before)")), "{log}");
        if text.contains("[[sweep.prepare]]") {
            // The medium policy exists now; other prepare settings must not reuse it silently.
            let mut other = args.clone();
            other.extend(["--prepare-set".to_string(), "learner.steps=5".into()]);
            let refused = offcomm(cwd.path(), &other);
            let log = String::from_utf8_lossy(&refused.stderr);
            assert!(!refused.status.success() && log.contains("this sweep: learner.steps = 5"), "{log}");
        }

        let report = offcomm(cwd.path(), &["report".to_string(), out.display().to_string()]);
        assert_success(&report);
        let md = String::from_utf8_lossy(&report.stdout);
        for line in text.lines().filter_map(|l| l.strip_prefix("name = \"")) {
            let name = line.trim_end_matches('"');
            assert!(md.contains(name), "{}: report lacks {name}:\n{md}", file.display());
        }
        assert!(md.contains("(n = 1)") && out.join("report.md").exists(), "{md}");
        assert_no_leftovers(cwd.path());
    }
}

/// Writes `<dir>/<name>.toml`: a sweep of one seed over config/room-expert-expert.toml (as
/// dataset `EE`) with one method per name in `methods` (its `learner.method`), and the line
/// `reuse` (may be empty) in its `[sweep]` table.
fn ee_sweep(dir: &Path, name: &str, methods: &[&str], reuse: &str) -> PathBuf {
    let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/room-expert-expert.toml");
    let mut text = format!(
        "[sweep]\nseeds = [1]\nparallel = 2\n{reuse}\n[[sweep.datasets]]\nname = \"EE\"\nconfig = \"{}\"\n",
        config.display()
    );
    for m in methods {
        text += &format!("[[sweep.methods]]\nname = \"{m}\"\nset = [\"learner.method=\\\"{m}\\\"\"]\n");
    }
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, text).unwrap();
    path
}

/// The arguments of `offcomm sweep <file> --out <out>` with TINY's settings and then `more`,
/// each as a `--set`.
fn tiny_sweep(file: &Path, out: &str, more: &[&str]) -> Vec<String> {
    let mut args = vec!["sweep".to_string(), file.display().to_string(), "--out".into(), out.into()];
    for kv in TINY.iter().chain(more) {
        args.extend(["--set".to_string(), kv.to_string()]);
    }
    args
}

/// A sweep whose file names another's folder in `reuse` copies the finished runs there that
/// train as its own would (same resolved config but for folders, same episodes), trains the
/// rest, and reuses nothing once a setting differs.
#[test]
fn a_sweep_reuses_another_sweeps_finished_runs_only_where_they_train_alike() {
    let cwd = tempfile::tempdir().unwrap();
    let sweep_file = |name: &str, methods: &[&str], reuse: &str| ee_sweep(cwd.path(), name, methods, reuse);
    let sweep = |file: &Path, out: &str, more: &[&str]| {
        let o = offcomm(cwd.path(), &tiny_sweep(file, out, more));
        assert_success(&o);
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    let run = |out: &str, method: &str| cwd.path().join(out).join("EE").join(method).join("seed1");
    sweep(&sweep_file("first", &["mhci"], ""), "first", &[]);

    let second = sweep_file("second", &["mhci", "imitation"], "reuse = [\"first\", \"missing\"]");
    let log = sweep(&second, "second", &[]);
    assert!(log.contains("(0 done before, 1 reused)") && log.contains("nothing to reuse in"), "{log}");
    assert!(log.contains("sweep: reused EE / mhci / seed 1 from"), "{log}");
    let eval = |out: &str, m: &str| std::fs::read_to_string(run(out, m).join("learner/eval.csv")).unwrap();
    assert_eq!(eval("second", "mhci"), eval("first", "mhci"));
    let from = std::fs::read_to_string(run("second", "mhci").join("reused-from")).unwrap();
    assert_eq!(Path::new(from.trim()), run("first", "mhci"));
    // The copy is this sweep's run: its own folders in its config, and it is finished.
    let cfg = std::fs::read_to_string(run("second", "mhci").join("config.toml")).unwrap();
    assert!(cfg.contains(&run("second", "mhci").display().to_string()) && !cfg.contains("first"), "{cfg}");
    assert!(
        run("second", "imitation").join("done").exists()
            && !run("second", "imitation").join("reused-from").exists()
    );
    let report = offcomm(cwd.path(), &["report".to_string(), "second".into()]);
    assert_success(&report);
    assert!(String::from_utf8_lossy(&report.stdout).contains("(n = 1)"));

    // Another setting: nothing of the first sweep trains as these runs would.
    let log = sweep(&second, "third", &["learner.steps=6"]);
    assert!(log.contains("(0 done before)") && !log.contains("sweep: reused"), "{log}");
    assert_no_leftovers(cwd.path());
}

/// A finished run is passed over only with the settings it trained with. A longer
/// `learner.steps` stops the sweep unless `--extend`, which trains the run on from its checkpoint
/// into the curve one longer run has; any other difference stops it with the keys that differ.
/// `--methods` runs part of the sweep.
#[test]
fn a_finished_run_is_extended_only_when_asked_and_then_is_one_longer_run() {
    let cwd = tempfile::tempdir().unwrap();
    let file = ee_sweep(cwd.path(), "ee", &["mhci", "imitation"], "");
    let sweep = |out: &str, more: &[&str]| {
        let mut args = tiny_sweep(&file, out, &[]);
        args.extend(["--methods", "mhci"].iter().chain(more).map(|a| a.to_string()));
        let o = offcomm(cwd.path(), &args);
        (o.status.success(), String::from_utf8_lossy(&o.stderr).into_owned())
    };
    let run = |out: &str, method: &str| cwd.path().join(out).join("EE").join(method).join("seed1");
    let (ok, log) = sweep("short", &[]);
    assert!(ok && run("short", "mhci").join("done").exists(), "{log}");
    assert!(!run("short", "imitation").exists(), "--methods mhci trained imitation: {log}");
    let (ok, log) = sweep("short", &["--methods", "nope"]);
    assert!(!ok && log.contains("no method `nope` in the sweep; it has mhci, imitation"), "{log}");

    let (ok, log) = sweep("short", &["--set", "learner.steps=8"]);
    assert!(!ok && log.contains("(4 steps): pass --extend"), "{log}");
    let (ok, log) = sweep("short", &["--set", "learner.batch_size=8"]);
    assert!(
        !ok && log.contains("finished with other settings")
            && log.contains("there: learner.batch_size = 4")
            && log.contains("this sweep: learner.batch_size = 8"),
        "{log}"
    );
    assert!(run("short", "mhci").join("done").exists(), "a refused sweep touched the run");

    let (ok, log) = sweep("short", &["--set", "learner.steps=8", "--extend"]);
    assert!(ok && log.contains("extending EE / mhci / seed 1 from 4 to 8 steps"), "{log}");
    assert!(
        log.contains("(0 done before, 1 to extend)") && run("short", "mhci").join("done").exists(),
        "{log}"
    );
    let (ok, log) = sweep("short", &["--set", "learner.steps=8", "--extend"]);
    assert!(ok && log.contains("(1 done before)"), "{log}");
    // The extended run is the run that trains 8 steps in one go, row for row; its training log
    // also keeps the row of step 4, where the shorter budget ended (a run logs its last step).
    let (ok, log) = sweep("long", &["--set", "learner.steps=8"]);
    assert!(ok, "{log}");
    let read =
        |out: &str, csv: &str| std::fs::read_to_string(run(out, "mhci").join("learner").join(csv)).unwrap();
    assert_eq!(read("short", "eval.csv"), read("long", "eval.csv"));
    let short = read("short", "train.csv");
    let kept: Vec<&str> = short.lines().filter(|l| !l.starts_with("4,")).collect();
    assert_eq!(kept.len() + 1, short.lines().count(), "{short}");
    assert_eq!(kept, read("long", "train.csv").lines().collect::<Vec<_>>());
    assert_no_leftovers(cwd.path());
}

/// A grid file has no seeds, datasets, methods, prepare runs, runs to reuse or runs to extend:
/// each of those options is refused with a message, before anything runs.
#[test]
fn a_grid_refuses_the_options_of_a_sweep() {
    let cwd = tempfile::tempdir().unwrap();
    let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/sweeps/figure1-game.toml");
    for option in [
        &["--seeds", "1"][..],
        &["--datasets", "x"],
        &["--methods", "x"],
        &["--prepare-set", "learner.steps=1"],
        &["--reuse", "x"],
        &["--extend"],
    ] {
        let mut args = vec!["sweep".to_string(), file.display().to_string(), "--out".into(), "g".into()];
        args.extend(option.iter().map(|s| s.to_string()));
        let o = offcomm(cwd.path(), &args);
        let log = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && log.contains("a grid has cells and runs"), "{option:?}: {log}");
        assert!(!cwd.path().join("g").exists(), "{option:?}: the grid started");
    }
}

/// A figure's grid at tiny size: two cells of each row count, two runs each, a few steps.
fn grid_runs_tiny_resumes_and_reports(file: &Path) {
    let cwd = tempfile::tempdir().unwrap();
    let out = cwd.path().join("grid");
    let mut args =
        vec!["sweep".to_string(), file.display().to_string(), "--out".into(), out.display().to_string()];
    for kv in [
        "grid.agents=[2, 3]",
        "grid.runs=2",
        "grid.size=64",
        "grid.eval_size=32",
        "grid.hidden=8",
        "grid.max_steps=20",
        "grid.eval_every=5",
        "grid.patience=2",
    ] {
        args.extend(["--set".to_string(), kv.to_string()]);
    }
    let first = offcomm(cwd.path(), &args);
    assert_success(&first);
    // A progress line per run, with the run's own seconds and the grid's so far.
    let log = String::from_utf8_lossy(&first.stderr);
    let progress = log.lines().filter(|l| l.starts_with("grid: [") && l.ends_with(" s in all)")).count();
    let rows = std::fs::read_to_string(out.join("runs.csv")).unwrap();
    let cells = rows
        .lines()
        .skip(1)
        .map(|l| l.split(',').take(2).collect::<Vec<_>>())
        .collect::<std::collections::BTreeSet<_>>();
    assert!(!cells.is_empty(), "{}: no cell ran:\n{rows}", file.display());
    // every cell: 2 runs x 2 methods
    assert_eq!(rows.lines().count() - 1, cells.len() * 4, "{rows}");
    assert_eq!(progress, cells.len() * 2, "{log}");
    let again = offcomm(cwd.path(), &args);
    assert_success(&again);
    let log = String::from_utf8_lossy(&again.stderr);
    assert!(log.contains(&format!("({} runs done before)", cells.len() * 2)), "{log}");
    let report = offcomm(cwd.path(), &["report".to_string(), out.display().to_string()]);
    assert_success(&report);
    let md = String::from_utf8_lossy(&report.stdout);
    assert!(md.contains("fit - scratch") && md.contains("(n = 2)"), "{md}");
    assert!(out.join("grid.png").exists() && out.join("report.md").exists());
}

fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else {
            out.push(p);
        }
    }
    out
}

/// Ctrl-C stops a grid once the runs in flight end: exit 130, every run it finished in
/// `runs.csv` with both methods, and the same folder resumes from them.
#[test]
fn an_interrupted_grid_keeps_its_finished_runs_and_resumes() {
    let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/sweeps/figure1-game.toml");
    let run = Run::new(&std::fs::read_to_string(file).unwrap());
    // One cell and more runs than the test could wait for: only the interrupt ends it.
    let sets = |runs: u32| -> Vec<String> {
        let runs = format!("grid.runs={runs}");
        let kvs = ["grid.agents=[2]", "grid.p=[4]", "grid.size=64", "grid.eval_size=32", "grid.hidden=8"];
        let steps = ["grid.max_steps=50", "grid.eval_every=5", "grid.patience=100", "grid.parallel=2"];
        kvs.into_iter()
            .chain(steps)
            .chain([runs.as_str()])
            .flat_map(|kv| ["--set".to_string(), kv.to_string()])
            .collect()
    };
    let csv = run.out().join("runs.csv");
    let rows = || std::fs::read_to_string(&csv).map_or(0, |t| t.lines().count().saturating_sub(1));
    let args = sets(100_000);
    let child = run.spawn("sweep", &args.iter().map(String::as_str).collect::<Vec<_>>());
    wait_until(LIMIT, "two finished runs", || rows() >= 4);
    kill(child.id(), libc::SIGINT);
    let stopped = wait_output(child, LIMIT);
    let log = String::from_utf8_lossy(&stopped.stderr);
    assert_eq!(stopped.status.code(), Some(130), "{log}");
    assert!(log.contains("grid: interrupted after") && log.contains("the same command resumes"), "{log}");

    // Runs are taken in order and the ones in flight finish: runs 0..d, each with both methods.
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut seen: Vec<(u32, String)> = text
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[3].parse().unwrap(), f[2].to_string())
        })
        .collect();
    seen.sort();
    let d = seen.len() as u32 / 2;
    let expected: Vec<(u32, String)> =
        (0..d).flat_map(|r| ["fit", "scratch"].map(|m| (r, m.to_string()))).collect();
    assert_eq!(seen, expected, "{text}");

    let resumed = run.run("sweep", &sets(d + 1).iter().map(String::as_str).collect::<Vec<_>>(), LIMIT);
    assert_success(&resumed);
    let log = String::from_utf8_lossy(&resumed.stderr);
    assert!(log.contains(&format!("({d} runs done before)")), "{log}");
    assert_eq!(rows(), 2 * (d as usize + 1), "{}", std::fs::read_to_string(&csv).unwrap());
}

/// `report --episodes N` scores each finished run's final policy on N held-out episodes, the
/// number `offcomm eval` prints for them, keeps that score beside the run, and computes it
/// again where the kept one does not read back or belongs to another policy file.
#[test]
fn a_report_scores_each_final_policy_on_the_episodes_asked_once() {
    let cwd = tempfile::tempdir().unwrap();
    let file = ee_sweep(cwd.path(), "one", &["mhci"], "");
    assert_success(&offcomm(cwd.path(), &tiny_sweep(&file, "one", &[])));
    let run = cwd.path().join("one/EE/mhci/seed1");
    let kept = run.join("learner/final-16.json");
    let report = |more: &[&str]| {
        let mut a = vec!["report".to_string(), "one".into()];
        a.extend(more.iter().map(|s| s.to_string()));
        let o = offcomm(cwd.path(), &a);
        assert_success(&o);
        (String::from_utf8_lossy(&o.stdout).into_owned(), String::from_utf8_lossy(&o.stderr).into_owned())
    };
    let table = |md: &str| md.lines().find(|l| l.starts_with("| EE |")).expect("a row for EE").to_string();

    let (md, log) = report(&["--episodes", "16"]);
    assert!(md.contains("the final policy's mean return on 16 held-out episodes"), "{md}");
    assert!(log.contains("final policy (step 4) on 16 episodes: mean return"), "{log}");
    let eval = offcomm(
        cwd.path(),
        &[
            "eval".into(),
            run.join("config.toml").display().to_string(),
            "--set".into(),
            "eval.episodes=16".into(),
        ],
    );
    assert_success(&eval);
    let printed = String::from_utf8_lossy(&eval.stdout);
    let printed = printed.split("mean return ").nth(1).and_then(|t| t.split([',', '\n']).next()).unwrap();
    let score: serde_json::Value = serde_json::from_slice(&std::fs::read(&kept).unwrap()).unwrap();
    assert_eq!(format!("{:.3}", score["mean_return"].as_f64().unwrap()), printed, "{score}");

    // Again: the kept score, nothing computed.
    let (again, log) = report(&["--episodes", "16"]);
    assert!(!log.contains("final policy (step"), "{log}");
    assert_eq!(table(&again), table(&md));
    // A kept score that does not read back, or says it is of another policy file, is not
    // believed: it is computed again, to the same number.
    let mut other = score.clone();
    other["policy_crc32"] = (score["policy_crc32"].as_u64().unwrap() ^ 1).into();
    other["mean_return"] = 1234.0.into();
    for bad in ["{\"format\": 1, \"mean_return\": ".to_string(), other.to_string()] {
        std::fs::write(&kept, &bad).unwrap();
        let (md3, log) = report(&["--episodes", "16"]);
        assert!(log.contains("final policy (step 4) on 16 episodes"), "{bad}: {log}");
        assert_eq!(table(&md3), table(&md), "{bad}");
    }
    // Without --episodes: the last evaluation, as before; --episodes 0 is an error.
    let (last, _) = report(&[]);
    assert!(last.contains("the final evaluation's mean return"), "{last}");
    let zero = offcomm(cwd.path(), &["report".into(), "one".into(), "--episodes".into(), "0".into()]);
    assert!(!zero.status.success() && String::from_utf8_lossy(&zero.stderr).contains("--episodes 0"));
    // A finished run without its policy file cannot be scored, and says so.
    std::fs::remove_file(run.join("learner/policy.bin")).unwrap();
    let lost = offcomm(cwd.path(), &["report".into(), "one".into(), "--episodes".into(), "16".into()]);
    let log = String::from_utf8_lossy(&lost.stderr);
    assert!(!lost.status.success() && log.contains("reading the final policy"), "{log}");
    assert_no_leftovers(cwd.path());
}
