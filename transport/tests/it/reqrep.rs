use std::sync::mpsc;
use std::thread;
use std::time::{Duration, Instant};

use offcomm_transport::{TransportError, TransportKind};

use crate::support::{both, pair, WAIT};

/// Requests of 0 B .. 1 MiB get their replies (the request reversed, plus its length), in
/// turn, from a server thread; the client may start before the server.
fn request_reply_round_trip(kind: TransportKind) {
    let (a, b) = pair(kind);
    let mut client = b.client("batches", 1024).unwrap();
    let (done, until_done) = mpsc::channel::<()>();
    let server = thread::spawn(move || {
        let mut server = a.server("batches", 1024).unwrap();
        let mut served = 0;
        while served < 5 {
            let handler = &mut |req: &[u8]| {
                let mut rep: Vec<u8> = req.iter().rev().copied().collect();
                rep.extend_from_slice(&(req.len() as u64).to_le_bytes());
                rep
            };
            if server.serve(WAIT, handler).unwrap() {
                served += 1;
            } else {
                panic!("no request came");
            }
        }
        let _ = until_done.recv_timeout(WAIT);
        drop(a);
    });
    for len in [0usize, 1, 100, 70_000, 1 << 20] {
        let req: Vec<u8> = (0..len).map(|i| (i % 253) as u8).collect();
        let rep = client.request(&req, WAIT).unwrap();
        assert_eq!(rep.len(), len + 8);
        assert!(rep[..len].iter().eq(req.iter().rev()), "reply to {len} bytes");
        assert_eq!(u64::from_le_bytes(rep[len..].try_into().unwrap()), len as u64);
    }
    done.send(()).unwrap();
    server.join().unwrap();
}
both!(request_reply_round_trip);

/// No server at all, or a server that does not answer in time: the request fails with
/// `Timeout` after about its timeout. `serve` with nothing asked says false.
fn request_times_out(kind: TransportKind) {
    let (a, b) = pair(kind);
    let mut client = b.client("nobody", 64).unwrap();
    let start = Instant::now();
    let err = client.request(b"anyone?", Duration::from_millis(300)).unwrap_err();
    assert!(matches!(err, TransportError::Timeout { .. }), "{err}");
    assert!(start.elapsed() >= Duration::from_millis(290) && start.elapsed() < Duration::from_secs(3));

    let mut server = a.server("slow", 64).unwrap();
    assert!(!server.serve(Duration::from_millis(100), &mut |_| unreachable!()).unwrap());
    let asker = thread::spawn(move || {
        let mut client = b.client("slow", 64).unwrap();
        // the first answer comes in time (and shows the link is up); the second comes late
        let first = client.request(b"now?", WAIT).map_err(|e| e.to_string());
        let second = client.request(b"now?", Duration::from_millis(300)).map_err(|e| e.to_string());
        (first, second, b)
    });
    assert!(server.serve(WAIT, &mut |_| b"here".to_vec()).unwrap());
    assert!(server
        .serve(WAIT, &mut |_| {
            thread::sleep(Duration::from_millis(600));
            b"too late".to_vec()
        })
        .unwrap());
    let (first, second, _b) = asker.join().unwrap();
    assert_eq!(first.unwrap(), b"here");
    let err = second.unwrap_err();
    assert!(err.contains("no reply within"), "{err}");
}
both!(request_times_out);
