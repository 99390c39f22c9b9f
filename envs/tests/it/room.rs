//! Room mechanics: moves, borders, sighting, rewards, episode ends, resets.

use offcomm_envs::{Env, Room, RoomView, StepOutcome, DOWN, LEFT, RIGHT, STAY, UP};

use crate::room;

fn views(env: &Room) -> Vec<RoomView> {
    let layout = env.layout();
    let mut obs = vec![0.0; layout.agents * layout.obs_dim()];
    env.obs(&mut obs);
    obs.chunks(layout.obs_dim()).map(|row| layout.decode(row)).collect()
}

/// Agent 0 of a 4x3 room at `from` takes `action` and ends at `to` (goals out of the way).
#[track_caller]
fn check_move(from: (usize, usize), action: u16, to: (usize, usize)) {
    let mut env = room(2, 4, 3);
    env.reset_to(&[3, 2], &[from, (0, 0)]);
    env.step(&[action, STAY]);
    let v = views(&env)[0];
    assert_eq!((v.x, v.y), to, "from {from:?} action {action}");
    assert_eq!(env.agent_cells().next(), Some(to));
}

#[test]
fn moves_and_borders() {
    check_move((1, 1), STAY, (1, 1));
    check_move((1, 1), UP, (1, 2));
    check_move((1, 1), DOWN, (1, 0));
    check_move((1, 1), LEFT, (0, 1));
    check_move((1, 1), RIGHT, (2, 1));
    check_move((0, 0), LEFT, (0, 0));
    check_move((0, 0), DOWN, (0, 0));
    check_move((3, 2), RIGHT, (3, 2));
    check_move((3, 2), UP, (3, 2));
    check_move((3, 0), DOWN, (3, 0));
    check_move((0, 2), LEFT, (0, 2));
}

#[test]
fn agents_may_share_a_cell() {
    let mut env = room(2, 4, 3);
    env.reset_to(&[3, 2], &[(0, 0), (1, 0)]);
    env.step(&[RIGHT, STAY]);
    let v = views(&env);
    assert_eq!((v[0].x, v[0].y), (v[1].x, v[1].y));
}

/// Agent 0 of a 4x3 room (goal 0 in column 2, goal 1 in column 0) at `cell` sees `owner`.
#[track_caller]
fn check_sight(cell: (usize, usize), owner: Option<usize>) {
    let mut env = room(2, 4, 3);
    env.reset_to(&[2, 0], &[cell, (3, 0)]);
    assert_eq!(views(&env)[0].goal_owner, owner, "at {cell:?}");
}

#[test]
fn goal_sighting() {
    check_sight((2, 1), Some(0)); // the cell above
    check_sight((2, 2), Some(0)); // own cell
    check_sight((0, 1), Some(1));
    check_sight((0, 2), Some(1));
    check_sight((2, 0), None); // two rows below
    check_sight((1, 1), None); // no goal in the column
    check_sight((3, 2), None);
}

/// The exact observation row of agent 0 at `cell`, reached flag clear.
#[track_caller]
fn check_obs(cell: (usize, usize), expected: &[f32]) {
    let mut env = room(2, 4, 3);
    env.reset_to(&[2, 0], &[cell, (3, 0)]);
    let mut obs = vec![0.0; 2 * env.layout().obs_dim()];
    env.obs(&mut obs);
    assert_eq!(&obs[..env.layout().obs_dim()], expected);
}

#[test]
fn observation_layout() {
    //         x: 4 one-hot     y: 3 one-hot   owner: 2   reached
    check_obs((2, 1), &[0., 0., 1., 0., 0., 1., 0., 1., 0., 0.]);
    check_obs((0, 2), &[1., 0., 0., 0., 0., 0., 1., 0., 1., 0.]);
    check_obs((3, 0), &[0., 0., 0., 1., 1., 0., 0., 0., 0., 0.]);
}

/// Agent 0 starts under its goal (column 1 of a 3x3 room) and plays `actions`; agent 1 stays
/// far from its goal. Each step's reward and agent 0's reached flag are as expected.
#[track_caller]
fn check_rewards(actions: &[u16], rewards: &[f32]) {
    let mut env = room(2, 3, 3);
    env.reset_to(&[1, 2], &[(1, 1), (0, 0)]);
    let got: Vec<f32> = actions.iter().map(|&a| env.step(&[a, STAY]).reward).collect();
    assert_eq!(got, rewards, "actions {actions:?}");
    let reached = rewards.iter().any(|&r| r > 0.0);
    assert_eq!(views(&env)[0].reached, reached);
}

#[test]
fn reward_the_first_arrival_only() {
    check_rewards(&[UP], &[1.0]);
    check_rewards(&[STAY, UP], &[0.0, 1.0]);
    check_rewards(&[UP, STAY, STAY], &[1.0, 0.0, 0.0]);
    check_rewards(&[UP, DOWN, UP, LEFT, RIGHT], &[1.0, 0.0, 0.0, 0.0, 0.0]);
    check_rewards(&[LEFT, UP, RIGHT], &[0.0, 0.0, 1.0]);
    check_rewards(&[DOWN, UP], &[0.0, 0.0]);
}

#[test]
fn shared_reward_counts_every_arrival_of_a_step() {
    let mut env = room(2, 3, 3);
    env.reset_to(&[1, 2], &[(1, 1), (2, 1)]);
    assert_eq!(env.step(&[UP, UP]), StepOutcome { reward: 2.0, terminated: true, truncated: false });
}

/// A 2-agent 3x3 room with `limit` steps, agents under their goals, plays the joint actions
/// `plan`; the outcomes are `expected`.
#[track_caller]
fn check_end(limit: u32, plan: &[[u16; 2]], expected: &[(f32, bool, bool)]) {
    let cfg = offcomm_envs::RoomConfig {
        agents: 2,
        width: Some(3),
        height: 3,
        episode_limit: limit,
        ..Default::default()
    };
    let mut env = Room::new(&cfg).unwrap();
    env.reset_to(&[1, 2], &[(1, 1), (2, 1)]);
    let got: Vec<(f32, bool, bool)> = plan
        .iter()
        .map(|a| {
            let o = env.step(a);
            (o.reward, o.terminated, o.truncated)
        })
        .collect();
    assert_eq!(got, expected, "limit {limit}, plan {plan:?}");
}

#[test]
fn termination_and_truncation() {
    // all reached: terminated
    check_end(5, &[[UP, UP]], &[(2.0, true, false)]);
    // reached one at a time, leaving the first goal does not matter
    check_end(5, &[[UP, STAY], [DOWN, UP]], &[(1.0, false, false), (1.0, true, false)]);
    // the limit without every goal: truncated
    check_end(2, &[[STAY, STAY], [UP, STAY]], &[(0.0, false, false), (1.0, false, true)]);
    // both on the last step: terminal wins
    check_end(2, &[[UP, STAY], [STAY, UP]], &[(1.0, false, false), (1.0, true, false)]);
    check_end(1, &[[UP, UP]], &[(2.0, true, false)]);
}

#[test]
#[should_panic(expected = "step after the episode ended")]
fn stepping_past_the_end_panics() {
    check_end(1, &[[STAY, STAY], [STAY, STAY]], &[]);
}

#[test]
fn reset_draws_distinct_columns_from_the_seed() {
    for (n, w) in [(8, 8), (3, 10), (1, 1), (5, 6)] {
        let mut env = room(n, w, 4);
        for seed in 0..200 {
            env.reset(seed);
            let mut goals: Vec<u16> = env.goal_columns().to_vec();
            goals.sort();
            goals.dedup();
            assert_eq!(goals.len(), n as usize);
            let cells: Vec<(usize, usize)> = env.agent_cells().collect();
            assert!(cells.iter().all(|&(x, y)| y == 0 && x < w as usize));
            let mut xs: Vec<usize> = cells.iter().map(|c| c.0).collect();
            xs.sort();
            xs.dedup();
            assert_eq!(xs.len(), n as usize);
        }
    }
    let mut a = room(8, 8, 4);
    let mut b = room(8, 8, 4);
    a.reset(7);
    b.reset(3);
    b.reset(7);
    assert_eq!(a.goal_columns(), b.goal_columns());
    assert!(a.agent_cells().eq(b.agent_cells()));
}

#[test]
fn state_layout() {
    let mut env = room(2, 5, 3);
    env.reset_to(&[4, 0], &[(2, 1), (0, 0)]);
    env.step(&[STAY, UP]);
    env.step(&[STAY, UP]); // agent 1 reaches its goal at (0, 2)
    let mut state = vec![0.0; 8];
    env.state(&mut state);
    assert_eq!(state, [0.5, 0.5, 1.0, 0.0, 0.0, 1.0, 0.0, 1.0]);
    let mut avail = vec![0; 10];
    env.avail(&mut avail);
    assert!(avail.iter().all(|&a| a == 1));
}
