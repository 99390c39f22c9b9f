//! The episode codec: round trips, and every kind of bad input refused with its typed error.

use offcomm_wire::{
    Ack, AckStatus, Acks, Control, EnvSpec, Episode, EpisodeBuilder, Message, Step, WireError, MAX_ACKS,
};

fn spec() -> EnvSpec {
    EnvSpec {
        name: "room".into(),
        n_agents: 2,
        obs_dim: 3,
        state_dim: 4,
        n_actions: 5,
        comm_dim: 2,
        episode_limit: 10,
    }
}

/// An episode of `steps` transitions with distinct values everywhere.
fn episode(steps: u32) -> Episode {
    let s = spec();
    let mut b = EpisodeBuilder::new(s.clone(), "expert1", 3, 7, 42);
    let row = |t: u32, w: u32| (0..w).map(|k| t as f32 + k as f32 / 8.0).collect::<Vec<_>>();
    let avail = vec![1u8; (s.n_agents * s.n_actions) as usize];
    b.observe(&row(0, s.n_agents * s.obs_dim), &row(0, s.state_dim), &avail);
    for t in 0..steps {
        let msgs = row(t, s.n_agents * s.n_agents * s.comm_dim);
        b.step(Step {
            actions: &[(t % 5) as u16, ((t + 1) % 5) as u16],
            messages: &msgs,
            reward: t as f32,
            terminated: t + 1 == steps,
        });
        b.observe(&row(t + 1, s.n_agents * s.obs_dim), &row(t + 1, s.state_dim), &avail);
    }
    b.finish().unwrap()
}

/// Decoding `bytes` fails with `expected`; so does the in-place check.
fn check_rejected(bytes: &[u8], expected: impl Fn(&WireError) -> bool) {
    let err = Episode::decode(bytes).unwrap_err();
    assert!(expected(&err), "decode gave {err:?}");
    let err = Episode::check_frame(bytes).unwrap_err();
    assert!(expected(&err), "check_frame gave {err:?}");
}

#[test]
fn round_trip() {
    for steps in [1, 2, 10] {
        let ep = episode(steps);
        let bytes = ep.encode();
        assert_eq!(bytes.len(), ep.encoded_len());
        assert_eq!(Episode::decode(&bytes).unwrap(), ep);
        let meta = Episode::check_frame(&bytes).unwrap();
        assert_eq!((meta.actor_id, meta.seq, meta.steps), (3, 7, steps));
        assert_eq!(meta.ret, ep.ret());
    }
}

#[test]
fn unaligned_frames_are_checked_too() {
    let bytes = episode(4).encode();
    let mut shifted = vec![0u8; bytes.len() + 1];
    shifted[1..].copy_from_slice(&bytes);
    assert_eq!(Episode::check_frame(&shifted[1..]).unwrap().seq, 7);
}

#[test]
fn truncated_bytes() {
    let bytes = episode(3).encode();
    for cut in [0, 5, 11, 20, bytes.len() / 2, bytes.len() - 1] {
        check_rejected(&bytes[..cut], |e| matches!(e, WireError::Truncated { .. } | WireError::Header(_)));
    }
}

#[test]
fn trailing_bytes() {
    let mut bytes = episode(3).encode();
    bytes.extend_from_slice(&[0, 0, 0, 0]);
    check_rejected(&bytes, |e| matches!(e, WireError::Trailing { extra: 4 }));
}

#[test]
fn bad_magic_and_version() {
    let mut bytes = episode(1).encode();
    bytes[0] = b'X';
    check_rejected(&bytes, |e| matches!(e, WireError::BadMagic { .. }));
    let mut bytes = episode(1).encode();
    bytes[4] = 99;
    check_rejected(&bytes, |e| matches!(e, WireError::Version { got: 99, .. }));
}

#[test]
fn wrong_shapes() {
    let mut ep = episode(3);
    ep.obs.pop();
    assert!(matches!(ep.validate(), Err(WireError::Shape { field: "obs", .. })));
    let mut ep = episode(3);
    ep.messages.push(0.0);
    assert!(matches!(ep.validate(), Err(WireError::Shape { field: "messages", .. })));
    // A header that claims more steps than the bytes carry.
    let mut lying = episode(3);
    lying.steps = 4;
    check_rejected(&lying.encode(), |e| matches!(e, WireError::Truncated { .. }));
}

#[test]
fn non_finite_values() {
    for (field, nan) in [("obs", f32::NAN), ("messages", f32::INFINITY), ("reward", f32::NEG_INFINITY)] {
        let mut ep = episode(3);
        match field {
            "obs" => ep.obs[5] = nan,
            "messages" => ep.messages[2] = nan,
            _ => ep.reward[1] = nan,
        }
        assert!(ep.validate().is_err());
        // Build the bytes from a valid episode, then poison them, so the decoder sees them.
        let good = episode(3);
        let mut bytes = good.encode();
        let idx = find_f32(
            &bytes,
            match field {
                "obs" => good.obs[5],
                "messages" => good.messages[2],
                _ => good.reward[1],
            },
            field,
        );
        bytes[idx..idx + 4].copy_from_slice(&nan.to_le_bytes());
        check_rejected(&bytes, |e| matches!(e, WireError::NonFinite { field: f, .. } if *f == field));
    }
}

/// Byte offset of the first occurrence of `v` in the array `field` of an encoded episode(3).
fn find_f32(bytes: &[u8], v: f32, field: &str) -> usize {
    let ep = episode(3);
    let start = bytes.len() - (ep.encoded_len() - 12 - header_len(bytes));
    let offset = match field {
        "obs" => 0,
        "messages" => 4 * (ep.obs.len() + ep.state.len()),
        _ => 4 * (ep.obs.len() + ep.state.len() + ep.messages.len()),
    };
    let at = start + offset;
    let mut i = at;
    while bytes[i..i + 4] != v.to_le_bytes() {
        i += 4;
    }
    i
}

fn header_len(bytes: &[u8]) -> usize {
    u32::from_le_bytes(bytes[8..12].try_into().unwrap()) as usize
}

#[test]
fn out_of_range_actions_and_flags() {
    let mut ep = episode(3);
    ep.actions[0] = 5;
    assert!(matches!(ep.validate(), Err(WireError::OutOfRange { field: "actions", .. })));
    let mut ep = episode(3);
    let a = ep.actions[1] as usize;
    ep.avail[5 + a] = 0; // agent 1's action at t = 0 becomes unavailable
    assert!(matches!(ep.validate(), Err(WireError::OutOfRange { field: "actions", index: 1, .. })));
    let mut ep = episode(3);
    ep.terminated[0] = 1;
    assert!(matches!(ep.validate(), Err(WireError::OutOfRange { field: "terminated", .. })));
    let mut ep = episode(3);
    ep.avail[0] = 2;
    assert!(matches!(ep.validate(), Err(WireError::OutOfRange { field: "avail", .. })));
}

#[test]
fn bad_header_values() {
    let mut ep = episode(3);
    ep.spec.n_agents = 0;
    assert!(matches!(ep.validate(), Err(WireError::Header(_))));
    let mut ep = episode(3);
    ep.spec.episode_limit = 2; // 3 steps over a limit of 2
    check_rejected(&ep.encode(), |e| matches!(e, WireError::OutOfRange { field: "steps", .. }));
    let mut bytes = episode(1).encode();
    bytes[12] = b'!';
    check_rejected(&bytes, |e| matches!(e, WireError::Header(_)));
}

#[test]
fn small_messages_round_trip_and_refuse_other_kinds() {
    let ack = |seq, status| Ack { actor_id: 1, seq, status };
    let answers = vec![
        ack(3, AckStatus::Stored),
        ack(4, AckStatus::Stored),
        ack(5, AckStatus::Rejected("bad".into())),
        ack(6, AckStatus::Stored),
        ack(9, AckStatus::Stored),
        ack(10, AckStatus::Duplicate),
    ];
    let acks = Acks::new(1, &answers);
    assert_eq!(acks.stored, vec![(3, 2), (6, 1), (9, 1)]);
    let back = Acks::decode(&acks.encode()).unwrap();
    assert_eq!(back, acks);
    let mut entries = back.entries().unwrap();
    entries.sort_by_key(|a| a.seq);
    assert_eq!(entries, answers);
    assert!(matches!(Control::decode(&acks.encode()), Err(WireError::WrongKind { .. })));
    assert!(matches!(Acks::decode(&episode(1).encode()), Err(WireError::WrongKind { .. })));
}

#[test]
fn acks_that_stand_for_too_many_answers_are_refused() {
    let huge = Acks { actor_id: 0, stored: vec![(0, MAX_ACKS + 1)], others: vec![] };
    assert!(matches!(Acks::decode(&huge.encode()).unwrap().entries(), Err(WireError::TooLarge { .. })));
    let wraps = Acks { actor_id: 0, stored: vec![(u64::MAX, 2)], others: vec![] };
    assert!(matches!(wraps.entries(), Err(WireError::OutOfRange { .. })));
}

#[test]
fn batches_pad_to_the_longest_episode_and_round_trip() {
    use offcomm_wire::Batch;
    let (short, long) = (episode(2), episode(5));
    let b =
        Batch::from_episodes(&spec(), vec!["expert1".into(), "expert2".into()], &[(0, &short), (1, &long)])
            .unwrap();
    assert_eq!((b.batch_size, b.max_steps), (2, 5));
    assert_eq!(b.filled, [1, 1, 0, 0, 0, 1, 1, 1, 1, 1]);
    // The short episode's padded observation rows are zero, its padded avail rows all ones.
    let obs_row = 2 * 3;
    assert!(b.obs[3 * obs_row..6 * obs_row].iter().all(|&x| x == 0.0));
    assert_eq!(&b.obs[..3 * obs_row], &short.obs[..]);
    assert!(b.avail.iter().all(|&a| a == 1));
    assert_eq!(&b.reward[5..], &long.reward[..]);
    assert_eq!(Batch::decode(&b.encode()).unwrap(), b);
    let bytes = b.encode();
    assert!(matches!(Batch::decode(&bytes[..bytes.len() - 1]), Err(WireError::Truncated { .. })));
    let mut bad = b.clone();
    bad.source[1] = 2;
    assert!(matches!(Batch::decode(&bad.encode()), Err(WireError::OutOfRange { field: "source", .. })));
}
