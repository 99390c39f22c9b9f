"""JaxMARL's SMAX on one CPU core, for comparison with `cargo bench -p offcomm-envs --bench smac_steps`.

Steps per second with uniformly random available actions, resets included (SMAX auto-resets), in
two ways: one environment stepped from Python through a jitted step (the way an actor steps one
env), and a batch of B environments vmapped and scanned for K steps inside one jitted call (SMAX's
best case). Run pinned to one core:

    python3 -m venv ~/.cache/offcomm/smax-venv
    ~/.cache/offcomm/smax-venv/bin/pip install "jax[cpu]" jaxmarl
    taskset -c 0 ~/.cache/offcomm/smax-venv/bin/python bench/smax_steps.py
"""

import os
import sys
import time

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")
os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import jaxmarl  # noqa: E402
from jaxmarl.environments.smax import map_name_to_scenario, Scenario  # noqa: E402


def scenarios():
    """(label, scenario, units); custom ones match our maps' unit counts with marines."""
    yield "3m (6 units, ~5z_vs_1ul)", map_name_to_scenario("3m"), 6
    yield "2s3z (10 units)", map_name_to_scenario("2s3z"), 10
    custom = lambda a, e: Scenario(jnp.zeros((a + e,), dtype=jnp.uint8), a, e, False, False)  # noqa: E731
    yield "11m_vs_1m (12 units, ~1o10b_vs_1r)", custom(11, 1), 12
    yield "10m_vs_10m (20 units, ~MMM)", custom(10, 10), 20


def bench(scenario, seconds, batch, scan):
    env = jaxmarl.make("SMAX", scenario=scenario)
    agents = env.agents

    def random_actions(key, state):
        avail = env.get_avail_actions(state)
        keys = jax.random.split(key, len(agents))
        return {a: jax.random.categorical(k, jnp.where(avail[a] > 0, 0.0, -1e9)) for a, k in zip(agents, keys)}

    def one(carry, _):
        key, state = carry
        key, k_act, k_step = jax.random.split(key, 3)
        _, state, _, _, _ = env.step(k_step, state, random_actions(k_act, state))
        return (key, state), None

    step1 = jax.jit(lambda carry: one(carry, None)[0])
    key = jax.random.PRNGKey(0)
    _, state = env.reset(key)
    carry = step1((key, state))
    jax.block_until_ready(carry)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        carry = step1(carry)
        n += 1
    jax.block_until_ready(carry)
    single = n / (time.perf_counter() - t0)

    def run_batch(keys, states):
        (keys, states), _ = jax.lax.scan(jax.vmap(one), (keys, states), None, length=scan)
        return keys, states

    run_batch = jax.jit(run_batch)
    keys = jax.random.split(key, batch)
    _, states = jax.vmap(env.reset)(keys)
    out = run_batch(keys, states)
    jax.block_until_ready(out)
    calls, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        out = run_batch(*out)
        calls += 1
    jax.block_until_ready(out)
    batched = calls * batch * scan / (time.perf_counter() - t0)
    return single, batched


def main():
    seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 3.0
    batch, scan = 64, 100
    print(f"jax {jax.__version__}, jaxmarl {getattr(jaxmarl, '__version__', '?')}, devices {jax.devices()}")
    print(f"{'scenario':38} {'1 env steps/s':>14} {'vmap ' + str(batch) + ' x scan ' + str(scan) + ' steps/s':>28}")
    for label, scenario, _ in scenarios():
        single, batched = bench(scenario, seconds, batch, scan)
        print(f"{label:38} {single:14.0f} {batched:28.0f}")


if __name__ == "__main__":
    main()
