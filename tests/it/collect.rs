//! The launcher collects exactly the configured episodes, intact and labelled, over both
//! transports, and survives an actor killed mid-run.

use std::collections::BTreeSet;
use std::time::Duration;

use offcomm_dataset::store::Dataset;

use crate::support::*;

const LIMIT: Duration = Duration::from_secs(120);

fn room(episodes: u64, agents: u32, extra: &str) -> String {
    format!(
        "[env]\nname = \"room\"\nagents = {agents}\n\n[collect]\nepisodes = {episodes}\nsources = [\"expert1\", \"expert2\"]\nseed = 3\n\n[actors]\ncount = 2\n{extra}"
    )
}

/// The dataset holds episodes 0..n exactly once each, every one decodes and validates, and
/// episode k carries the label of source k % 2 and the return of an expert (every goal).
fn check_dataset(run: &Run, n: u64, agents: u32) {
    let ds = Dataset::open(&run.dataset()).unwrap();
    assert_eq!(ds.len() as u64, n, "episode count");
    let mut seqs = BTreeSet::new();
    for i in 0..ds.len() {
        let ep = ds.episode(i).unwrap();
        ep.validate().unwrap();
        assert!(seqs.insert(ep.seq), "episode {} stored twice", ep.seq);
        let expected = if ep.seq.is_multiple_of(2) { "expert1" } else { "expert2" };
        assert_eq!(ep.source, expected, "label of episode {}", ep.seq);
        assert!(ep.actor_id < 2);
        assert_eq!(ep.ret(), agents as f32, "expert episode {} reached every goal", ep.seq);
    }
    assert_eq!(seqs, (0..n).collect::<BTreeSet<_>>());
}

#[test]
fn two_actors_over_iceoryx2_collect_exactly_the_configured_episodes() {
    let run = Run::new(&room(120, 8, ""));
    let out = run.run("collect", &[], LIMIT);
    assert_success(&out);
    check_dataset(&run, 120, 8);
    let table = String::from_utf8_lossy(&out.stdout);
    assert!(table.contains("expert1") && table.contains("expert2"), "summary table:\n{table}");
    assert!(run.out().join("config.toml").exists(), "resolved config written beside the outputs");
    assert_no_leftovers(run.dir.path());
}

#[test]
fn two_actors_over_zenoh_on_loopback_collect_exactly_the_configured_episodes() {
    let port = free_port();
    let transport = format!(
        "\n[transport]\nkind = \"zenoh\"\nlisten = [\"tcp/127.0.0.1:{port}\"]\nconnect = [\"tcp/127.0.0.1:{port}\"]\n"
    );
    let run = Run::new(&room(120, 8, &transport));
    let out = run.run("collect", &[], LIMIT);
    assert_success(&out);
    check_dataset(&run, 120, 8);
    assert_no_leftovers(run.dir.path());
}

#[test]
fn an_actor_killed_mid_run_is_restarted_and_the_count_completes_without_duplicates() {
    // One episode in flight per actor: every episode waits for its durable ack, so the run
    // lasts long enough to kill an actor in the middle of it.
    let n = 1500;
    let run = Run::new(&room(n, 4, "in_flight = 1\n"));
    let child = run.spawn("collect", &[]);
    let seg = run.dataset().join("seg-000000.ocs");
    wait_until(LIMIT, "the first episodes on disk", || {
        std::fs::metadata(&seg).is_ok_and(|m| m.len() > 64 << 10)
    });
    let actor0 = processes_mentioning(run.dir.path())
        .into_iter()
        .find(|&pid| cmdline(pid).contains(" actor ") && cmdline(pid).contains("--id 0"))
        .expect("actor 0 is running");
    kill(actor0, 9);
    let out = wait_output(child, LIMIT);
    assert_success(&out);
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(log.contains("actor 0 died (killed by signal 9"), "launcher log:\n{log}");
    check_dataset(&run, n, 4);
    assert_no_leftovers(run.dir.path());
}

fn cmdline(pid: u32) -> String {
    std::fs::read(format!("/proc/{pid}/cmdline"))
        .map(|b| String::from_utf8_lossy(&b).replace('\0', " "))
        .unwrap_or_default()
}
