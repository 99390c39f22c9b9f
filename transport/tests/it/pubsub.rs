use std::sync::mpsc;
use std::thread;
use std::time::{Duration, Instant};

use offcomm_transport::{Delivery, TopicOpts, TransportKind};

use crate::support::{both, check_frame, frame_len, pair, write_frame, WAIT};

fn queue(depth: usize, initial_max_len: usize) -> TopicOpts {
    TopicOpts { delivery: Delivery::Queue { depth }, initial_max_len }
}

const LATEST: TopicOpts = TopicOpts { delivery: Delivery::Latest, initial_max_len: 256 };

/// 1000 frames of 1 B .. 1 MiB arrive in order, none lost, none extra, through a small queue
/// (the publisher outpaces the subscriber and must wait) and from a small first size (iceoryx2
/// grows its shared memory on the way).
fn queue_delivers_all_in_order(kind: TransportKind) {
    const N: usize = 1000;
    let (a, b) = pair(kind);
    let opts = queue(8, 4096);
    let mut sub = a.subscriber("frames", opts).unwrap();
    let (done, until_done) = mpsc::channel::<()>();
    let sender = thread::spawn(move || {
        let mut publisher = b.publisher("frames", opts).unwrap();
        assert!(publisher.wait_for_subscriber(WAIT).unwrap(), "no subscriber");
        for i in 0..N {
            publisher.send_with(frame_len(i), &mut |out| write_frame(i, out)).unwrap();
        }
        let _ = until_done.recv_timeout(WAIT); // the publisher stays until all is received
    });
    for i in 0..N {
        let mut checked = Err(String::new());
        assert!(sub.recv(WAIT, &mut |frame| checked = check_frame(i, frame)).unwrap(), "frame {i} missing");
        checked.unwrap();
    }
    assert!(!sub.recv(Duration::from_millis(200), &mut |_| ()).unwrap(), "a frame too many");
    done.send(()).unwrap();
    sender.join().unwrap();
}
both!(queue_delivers_all_in_order);

/// Two publishers (each its own thread and endpoint) to one subscriber: every frame of each
/// arrives, in its publisher's order.
fn two_publishers_one_subscriber(kind: TransportKind) {
    const N: u64 = 300;
    let (a, b) = pair(kind);
    let opts = queue(4, 1024);
    let mut sub = a.subscriber("episodes", opts).unwrap();
    let (done, until_done) = mpsc::channel::<()>();
    let until_done = std::sync::Arc::new(std::sync::Mutex::new(until_done));
    let senders: Vec<_> = (0..2u8)
        .map(|who| {
            let (b, until_done) = (b.clone(), until_done.clone());
            thread::spawn(move || {
                let mut publisher = b.publisher("episodes", opts).unwrap();
                assert!(publisher.wait_for_subscriber(WAIT).unwrap(), "no subscriber");
                for i in 0..N {
                    let len = 9 + (i as usize * 977) % 40_000;
                    publisher
                        .send_with(len, &mut |out| {
                            out.fill(who);
                            out[1..9].copy_from_slice(&i.to_le_bytes());
                        })
                        .unwrap();
                }
                let _ = until_done.lock().unwrap().recv_timeout(WAIT);
            })
        })
        .collect();
    let mut next = [0u64; 2];
    while next.iter().sum::<u64>() < 2 * N {
        let mut frame_of = None;
        assert!(
            sub.recv(WAIT, &mut |f| frame_of = Some((f[0], u64::from_le_bytes(f[1..9].try_into().unwrap()))))
                .unwrap(),
            "missing frames: {next:?}"
        );
        let (who, i) = frame_of.unwrap();
        assert_eq!(i, next[who as usize], "publisher {who} out of order");
        next[who as usize] += 1;
    }
    assert!(!sub.recv(Duration::from_millis(200), &mut |_| ()).unwrap(), "a frame too many");
    drop(done); // wakes both senders
    senders.into_iter().for_each(|s| s.join().unwrap());
}
both!(two_publishers_one_subscriber);

fn recv_value(sub: &mut Box<dyn offcomm_transport::Subscriber>, timeout: Duration) -> Option<u32> {
    let mut value = None;
    sub.recv(timeout, &mut |f| value = Some(u32::from_le_bytes(f[..4].try_into().unwrap()))).unwrap();
    value
}

fn send_value(publisher: &mut Box<dyn offcomm_transport::Publisher>, v: u32) {
    // weights-like frames: a few KiB, the value repeated
    publisher
        .send_with(4096, &mut |out| out.chunks_exact_mut(4).for_each(|c| c.copy_from_slice(&v.to_le_bytes())))
        .unwrap();
}

/// `Latest`: a subscriber that joins after the publisher went quiet still gets the last frame;
/// then it sees new frames, the newest last, never an older one after a newer.
fn latest_reaches_late_joiner(kind: TransportKind) {
    let (a, b) = pair(kind);
    let mut publisher = b.publisher("weights", LATEST).unwrap();
    for v in 1..=3 {
        send_value(&mut publisher, v);
    }
    let mut late = a.subscriber("weights", LATEST).unwrap();
    assert_eq!(recv_value(&mut late, WAIT), Some(3), "late joiner missed the last frame");
    assert_eq!(recv_value(&mut late, Duration::from_millis(200)), None, "the same frame twice");

    for v in 4..=50 {
        send_value(&mut publisher, v);
    }
    let mut last = 3;
    let deadline = Instant::now() + WAIT;
    while last < 50 {
        let v = recv_value(&mut late, deadline - Instant::now()).expect("the newest frame never came");
        assert!(v > last, "{v} after {last}");
        last = v;
    }
    assert_eq!(recv_value(&mut late, Duration::from_millis(200)), None);
}
both!(latest_reaches_late_joiner);

/// `recv` on a quiet topic waits its timeout (not much less, not much more) and says false.
fn recv_times_out(kind: TransportKind) {
    let (a, _b) = pair(kind);
    for opts in [queue(4, 64), LATEST] {
        let mut sub = a.subscriber(if opts == LATEST { "quiet-latest" } else { "quiet" }, opts).unwrap();
        let start = Instant::now();
        assert!(!sub.recv(Duration::from_millis(300), &mut |_| panic!("nothing was sent")).unwrap());
        let waited = start.elapsed();
        assert!(waited >= Duration::from_millis(290) && waited < Duration::from_secs(3), "waited {waited:?}");
    }
}
both!(recv_times_out);

/// zenoh between two transports that both listen and one connects, frames both ways: two
/// machines on 127.0.0.1.
#[test]
fn zenoh_two_machines_both_ways() {
    use crate::support::{config, endpoint, free_port, namespace};
    use offcomm_transport::Transport;
    let ns = namespace();
    let (pa, pb) = (endpoint(free_port()), endpoint(free_port()));
    let a = Transport::new(config(TransportKind::Zenoh, &ns, std::slice::from_ref(&pa), &[]));
    let b = Transport::new(config(TransportKind::Zenoh, &ns, &[pb], &[pa]));
    let opts = queue(4, 64);
    let mut at_a = a.subscriber("to-a", opts).unwrap();
    let mut at_b = b.subscriber("to-b", opts).unwrap();
    let mut from_b = b.publisher("to-a", opts).unwrap();
    let mut from_a = a.publisher("to-b", opts).unwrap();
    assert!(from_b.wait_for_subscriber(WAIT).unwrap() && from_a.wait_for_subscriber(WAIT).unwrap());
    from_b.send(b"hello a").unwrap();
    from_a.send(b"hello b").unwrap();
    let mut got = Vec::new();
    assert!(at_a.recv(WAIT, &mut |f| got = f.to_vec()).unwrap());
    assert_eq!(got, b"hello a");
    assert!(at_b.recv(WAIT, &mut |f| got = f.to_vec()).unwrap());
    assert_eq!(got, b"hello b");
}

/// iceoryx2 never takes SIGTERM/SIGINT away from the process (it would, had it installed its
/// own handlers): the launcher stops children with SIGTERM. The disposition may be "ignore"
/// rather than the default: a shell without job control starts a background command with
/// SIGINT ignored, and the tests inherit that; what must not be there is a handler.
#[test]
fn iceoryx2_leaves_signal_dispositions_alone() {
    let (a, b) = pair(TransportKind::Iceoryx2);
    let mut sub = a.subscriber("sig", queue(2, 64)).unwrap();
    let mut publisher = b.publisher("sig", queue(2, 64)).unwrap();
    publisher.send(b"x").unwrap();
    assert!(sub.recv(WAIT, &mut |_| ()).unwrap());
    for signal in [libc::SIGTERM, libc::SIGINT] {
        // SAFETY: querying (not changing) the disposition into a zeroed struct
        let handler = unsafe {
            let mut old: libc::sigaction = std::mem::zeroed();
            assert_eq!(libc::sigaction(signal, std::ptr::null(), &mut old), 0);
            old.sa_sigaction
        };
        assert!(
            handler == libc::SIG_DFL || handler == libc::SIG_IGN,
            "signal {signal} has a handler ({handler:#x})"
        );
    }
}

/// An empty frame is a frame too.
fn empty_frame(kind: TransportKind) {
    let (a, b) = pair(kind);
    let mut sub = a.subscriber("empty", queue(2, 0)).unwrap();
    let mut publisher = b.publisher("empty", queue(2, 0)).unwrap();
    assert!(publisher.wait_for_subscriber(WAIT).unwrap());
    publisher.send(&[]).unwrap();
    publisher.send(b"x").unwrap();
    let mut got = vec![b"-".to_vec(); 2];
    for g in got.iter_mut() {
        assert!(sub.recv(WAIT, &mut |f| *g = f.to_vec()).unwrap());
    }
    assert_eq!(got, [b"".to_vec(), b"x".to_vec()]);
}
both!(empty_frame);

/// `Transport` goes into threads; its clones share one node / session.
#[test]
fn transport_is_send_sync_clone() {
    fn check<T: Send + Sync + Clone + 'static>() {}
    check::<offcomm_transport::Transport>();
}

/// iceoryx2: a publisher opened after its subscriber may send at once (no
/// `wait_for_subscriber`), far more than the subscriber's buffer: nothing is lost.
#[test]
fn iceoryx2_new_publisher_may_send_at_once() {
    const N: u64 = 500;
    let (a, b) = pair(TransportKind::Iceoryx2);
    let mut sub = a.subscriber("at-once", queue(2, 64)).unwrap();
    let (done, until_done) = mpsc::channel::<()>();
    let sender = thread::spawn(move || {
        let mut publisher = b.publisher("at-once", queue(2, 64)).unwrap();
        for i in 0..N {
            publisher.send(&i.to_le_bytes()).unwrap();
        }
        let _ = until_done.recv_timeout(WAIT);
    });
    // not reading for a while: the frames beyond the buffer must wait, not vanish
    thread::sleep(Duration::from_millis(100));
    for i in 0..N {
        let mut got = None;
        assert!(sub.recv(WAIT, &mut |f| got = Some(u64::from_le_bytes(f.try_into().unwrap()))).unwrap());
        assert_eq!(got, Some(i));
    }
    done.send(()).unwrap();
    sender.join().unwrap();
}
