use std::net::TcpListener;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use offcomm_transport::{Transport, TransportConfig, TransportKind};

/// Generous bound on any single wait in these tests; a healthy run takes milliseconds.
pub const WAIT: Duration = Duration::from_secs(20);

/// Runs a test function once per transport kind: `both!(name)` makes `name::iceoryx2` and
/// `name::zenoh`.
macro_rules! both {
    ($name:ident) => {
        mod $name {
            #[test]
            fn iceoryx2() {
                super::$name(offcomm_transport::TransportKind::Iceoryx2);
            }
            #[test]
            fn zenoh() {
                super::$name(offcomm_transport::TransportKind::Zenoh);
            }
        }
    };
}
pub(crate) use both;

/// A namespace no other test (in this or another process) uses.
pub fn namespace() -> String {
    static NEXT: AtomicUsize = AtomicUsize::new(0);
    format!("it{}x{}", std::process::id(), NEXT.fetch_add(1, Ordering::Relaxed))
}

/// A TCP port that was free a moment ago.
pub fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

pub fn endpoint(port: u16) -> String {
    format!("tcp/127.0.0.1:{port}")
}

pub fn config(
    kind: TransportKind,
    namespace: &str,
    listen: &[String],
    connect: &[String],
) -> TransportConfig {
    TransportConfig {
        kind,
        namespace: namespace.to_owned(),
        listen: listen.to_vec(),
        connect: connect.to_vec(),
        ..TransportConfig::default()
    }
}

/// Two transports of one namespace: `a` listens on a fresh port, `b` connects to it (zenoh);
/// two nodes (iceoryx2).
pub fn pair(kind: TransportKind) -> (Transport, Transport) {
    let ns = namespace();
    let ep = [endpoint(free_port())];
    (Transport::new(config(kind, &ns, &ep, &[])), Transport::new(config(kind, &ns, &[], &ep)))
}

/// Frame `i` of a test stream: its length runs through 1 B .. 1 MiB.
pub fn frame_len(i: usize) -> usize {
    ((1usize << (i % 21)) + i % 7).min(1 << 20)
}

fn tag(i: usize) -> u8 {
    (i * 31 % 251) as u8
}

/// Writes frame `i`: every byte is `tag(i)`, then the first 8 bytes (if there are 8) hold `i`.
pub fn write_frame(i: usize, out: &mut [u8]) {
    out.fill(tag(i));
    if out.len() >= 8 {
        out[..8].copy_from_slice(&(i as u64).to_le_bytes());
    }
}

/// Checks that `frame` is frame `i` (length, index, and bytes at a stride).
pub fn check_frame(i: usize, frame: &[u8]) -> Result<(), String> {
    if frame.len() != frame_len(i) {
        return Err(format!("frame {i}: {} bytes, expected {}", frame.len(), frame_len(i)));
    }
    if frame.len() >= 8 {
        let got = u64::from_le_bytes(frame[..8].try_into().unwrap());
        if got != i as u64 {
            return Err(format!("expected frame {i}, got frame {got}"));
        }
    }
    let body = if frame.len() >= 8 { &frame[8..] } else { frame };
    if body.iter().step_by(4093).chain(body.last()).any(|&b| b != tag(i)) {
        return Err(format!("frame {i}: wrong content"));
    }
    Ok(())
}
