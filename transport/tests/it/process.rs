use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use offcomm_transport::{Delivery, TopicOpts, Transport, TransportKind};

use crate::support::{both, config, endpoint, free_port, namespace, WAIT};

/// Set in the child process: `<kind>,<namespace>,<endpoint>`.
const CHILD_ENV: &str = "OFFCOMM_TRANSPORT_TEST_CHILD";
const OPTS: TopicOpts = TopicOpts { delivery: Delivery::Queue { depth: 4 }, initial_max_len: 1 << 16 };

/// Does nothing in a normal run. In the child process that `killed_publisher_is_cleaned_up`
/// starts (this test binary again, with `CHILD_ENV` set) it publishes until it is killed.
#[test]
fn child_publisher() {
    let Ok(spec) = std::env::var(CHILD_ENV) else { return };
    let [kind, ns, ep]: [&str; 3] = spec.split(',').collect::<Vec<_>>().try_into().unwrap();
    let kind = if kind == "zenoh" { TransportKind::Zenoh } else { TransportKind::Iceoryx2 };
    let t = Transport::new(config(kind, ns, &[], &[ep.to_owned()]));
    let mut publisher = t.publisher("frames", OPTS).unwrap();
    assert!(publisher.wait_for_subscriber(WAIT).unwrap());
    let deadline = Instant::now() + WAIT;
    while Instant::now() < deadline {
        publisher.send(b"child").unwrap();
        std::thread::sleep(Duration::from_millis(5));
    }
    panic!("the parent never killed this child");
}

/// Pids of the iceoryx2 nodes (alive or dead) that still exist.
fn iceoryx2_node_pids() -> Vec<i32> {
    use iceoryx2::node::NodeView;
    use iceoryx2::prelude::*;
    let mut pids = Vec::new();
    Node::<ipc_threadsafe::Service>::list(Config::global_config(), |state| {
        let details = match &state {
            NodeState::Alive(v) => v.details().clone(),
            NodeState::Dead(v) => v.details().clone(),
            _ => None,
        };
        pids.extend(details.map(|d| d.process_id().value()));
        CallbackProgression::Continue
    })
    .unwrap();
    pids
}

/// A publishing child is SIGKILLed; after reaping it, `cleanup_dead` leaves no trace of its
/// node and a new publisher on the same topic reaches the old subscriber.
fn killed_publisher_is_cleaned_up(kind: TransportKind) {
    let ns = namespace();
    let ep = endpoint(free_port());
    let t = Transport::new(config(kind, &ns, std::slice::from_ref(&ep), &[]));
    let mut sub = t.subscriber("frames", OPTS).unwrap();
    let kind_name = if kind == TransportKind::Zenoh { "zenoh" } else { "iceoryx2" };
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args(["--exact", "process::child_publisher", "--test-threads=1", "--nocapture"])
        .env(CHILD_ENV, format!("{kind_name},{ns},{ep}"))
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    // ready once its first frame is here
    let mut first = Vec::new();
    let ready = sub.recv(WAIT, &mut |f| first = f.to_vec()).unwrap();
    let pid = child.id() as i32;
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap(); // reap: a zombie would still count as alive
    assert!(ready, "the child never published");
    assert_eq!(first, b"child");

    t.cleanup_dead().unwrap();
    if kind == TransportKind::Iceoryx2 {
        // (another process's node creation may have cleaned it up first: either way it is gone)
        assert!(!iceoryx2_node_pids().contains(&pid), "the dead child's node is still there");
    }

    let mut publisher = t.publisher("frames", OPTS).unwrap();
    assert!(publisher.wait_for_subscriber(WAIT).unwrap());
    publisher.send(b"after").unwrap();
    let deadline = Instant::now() + WAIT;
    let mut got = Vec::new();
    while got != b"after" {
        // frames the child sent before it died may come first
        let left = deadline.saturating_duration_since(Instant::now());
        assert!(sub.recv(left, &mut |f| got = f.to_vec()).unwrap(), "the new publisher's frame never came");
        assert!(got == b"after" || got == b"child", "{got:?}");
    }
}
both!(killed_publisher_is_cleaned_up);
