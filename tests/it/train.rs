//! The learner in the pipeline: `offcomm run` collects, trains with evaluation actors and
//! prints the scores; a learner killed mid-run is restarted, resumes from its checkpoint and
//! draws the same curve as an uninterrupted run; the trained policy collects a `medium`
//! dataset and `offcomm eval` scores it, with its messages and without.

use std::time::Duration;

use crate::support::*;

const LIMIT: Duration = Duration::from_secs(240);

/// Room with 4 agents, small networks and few steps: a run of a few seconds.
fn config(extra: &str) -> String {
    format!(
        r#"[env]
name = "room"
agents = 4
height = 3
episode_limit = 10

[collect]
episodes = 40
sources = ["expert1", "expert2"]
seed = 5

[actors]
count = 1

[learner]
steps = 40
batch_size = 8
critic_hidden = 32
rnn_hidden = 16
comm_hidden = 16
eval_every = 10
checkpoint_every = 10
log_every = 5
seed = 3

[eval]
actors = 2
episodes = 6
{extra}"#
    )
}

fn read(run: &Run, file: &str) -> String {
    std::fs::read_to_string(run.out().join("learner").join(file)).unwrap()
}

fn steps_of(csv: &str) -> Vec<u64> {
    csv.lines().skip(1).map(|l| l.split(',').next().unwrap().parse().unwrap()).collect()
}

#[test]
fn run_collects_trains_evaluates_and_prints_the_scores() {
    let run = Run::new(&config(""));
    let out = run.run("run", &[], LIMIT);
    assert_success(&out);
    let table = String::from_utf8_lossy(&out.stdout);
    assert!(table.contains("mean return") && table.contains("Table 5"), "scores table:\n{table}");
    assert_eq!(steps_of(&read(&run, "train.csv")), (1..=8).map(|i| 5 * i).collect::<Vec<_>>());
    let eval = read(&run, "eval.csv");
    assert_eq!(steps_of(&eval), [0, 10, 20, 30, 40], "every published version is scored once:\n{eval}");
    for line in eval.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        assert_eq!(f[1], "6", "all evaluation episodes, from both evaluation actors: {line}");
        let success: f64 = f[3].parse().unwrap();
        assert!((0.0..=1.0).contains(&success));
    }
    let heads = read(&run, "heads.csv");
    assert!(heads.starts_with("source,messages,head0,head1,head2") && heads.contains("expert2"), "{heads}");
    let weights = read(&run, "actor_weights.csv");
    assert!(
        weights.starts_with(
            "source,agent_steps,step_share,weight_share,mean_advantage,advantage_sd,critic_best_share,\
             effective_share,policy_prob\n"
        ) && weights.contains("expert2"),
        "{weights}"
    );
    let column = |i: usize| -> Vec<f64> {
        weights.lines().skip(1).map(|l| l.split(',').nth(i).unwrap().parse::<f64>().unwrap()).collect()
    };
    let share: f64 = column(3).iter().sum();
    assert!((share - 1.0).abs() < 1e-3, "the weight shares sum to 1:\n{weights}");
    assert!(column(4).iter().all(|x| x.is_finite()), "{weights}");
    let shares = || column(6).into_iter().chain(column(7)).chain(column(8));
    assert!(column(5).iter().all(|&x| x >= 0.0) && shares().all(|x| (0.0..=1.0).contains(&x)), "{weights}");
    let png = std::fs::read(run.out().join("learner").join("curve.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    assert!(run.out().join("learner").join("policy.bin").exists());
    assert_no_leftovers(run.dir.path());

    // The trained policy as a behaviour source, and scored on its own.
    let policy = run.out().join("learner").join("policy.bin");
    let medium = Run::new(&config("\n[dataset]\ndir = \"medium\"\n"));
    let sets = [
        "--set".to_string(),
        "collect.sources=[\"medium\"]".into(),
        "--set".into(),
        format!("collect.policy=\"{}\"", policy.display()),
        "--set".into(),
        "collect.episodes=12".into(),
    ];
    let args: Vec<&str> = sets.iter().map(String::as_str).collect();
    let out = medium.run("collect", &args, LIMIT);
    assert_success(&out);
    let info = String::from_utf8_lossy(&out.stdout);
    assert!(info.contains("medium") && info.contains("12"), "{info}");
    // `offcomm eval` on the trained policy, with `extra` arguments: its line.
    let eval = |extra: &[&str]| {
        let out =
            medium.run("eval", &[&args[..4], &["--policy", policy.to_str().unwrap()], extra].concat(), LIMIT);
        assert_success(&out);
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    let line = eval(&[]);
    assert!(line.contains("weights of step 40") && line.contains("6 held-out episodes"), "{line}");
    let line = eval(&["--set", "eval.mute=true"]);
    assert!(line.contains("6 held-out episodes, messages muted"), "{line}");
    assert_no_leftovers(medium.dir.path());
}

#[test]
fn a_killed_learner_resumes_from_its_checkpoint_with_the_same_curve() {
    let whole = Run::new(&config(""));
    assert_success(&whole.run("run", &[], LIMIT));

    let cut = Run::new(&config(""));
    assert_success(&cut.run("collect", &[], LIMIT));
    let child = cut.spawn("train", &["--set", "learner.steps=400"]);
    // Once a checkpoint past step 10 exists, SIGKILL the learner; the launcher restarts it.
    let checkpoint = cut.out().join("learner").join("checkpoint.ot");
    wait_until(LIMIT, "the first checkpoint", || checkpoint.exists());
    let learner = loop {
        let pids: Vec<u32> = processes_mentioning(cut.dir.path())
            .into_iter()
            .filter(|&p| {
                std::fs::read(format!("/proc/{p}/cmdline")).is_ok_and(|c| {
                    c.starts_with(BIN.as_bytes()) && String::from_utf8_lossy(&c).contains("\0learner\0")
                })
            })
            .collect();
        if let Some(&p) = pids.first() {
            break p;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    kill(learner, libc::SIGKILL);
    let out = wait_output(child, LIMIT);
    assert_success(&out);
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(log.contains("learner died") && log.contains("resuming from"), "{log}");
    // The uninterrupted run trained 40 steps; this one 400 with the same seed: the first 40
    // rows must agree exactly.
    let (a, b) = (read(&whole, "train.csv"), read(&cut, "train.csv"));
    let head = |s: &str, n: usize| s.lines().take(n + 1).collect::<Vec<_>>().join("\n");
    assert_eq!(head(&a, 8), head(&b, 8), "the resumed curve differs");
    assert_eq!(steps_of(&b), (1..=80).map(|i| 5 * i).collect::<Vec<_>>(), "rows once each");
    let (ea, eb) = (read(&whole, "eval.csv"), read(&cut, "eval.csv"));
    assert_eq!(head(&ea, 4), head(&eb, 4), "the resumed evaluation differs");
    assert_no_leftovers(whole.dir.path());
    assert_no_leftovers(cut.dir.path());
}
