"""Asynchronous serving (`--prefetch`) over real loopback sockets: a chunk is predicted while the
robot keeps stepping, and takes over with exactly the actions the in-process runner computes."""

import time

import numpy as np
import pytest

from moedp.policy.runner import PolicyRunner
from moedp.serve.client import PolicyClient
from moedp.serve.server import PolicyServer, PolicyService

from helpers import RecordPredictions
from test_serve import run_dir, tiny_policy  # noqa: F401 (run_dir: a fixture)

TA, TO = 8, 2


def observation(t: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(t)
    return {
        "robot0_eef_pos": np.array([t, *rng.normal(size=2)], np.float32),
        "object": rng.normal(size=4).astype(np.float32),
    }


@pytest.fixture(scope="module")
def policy():
    return tiny_policy()


def robot_loop(server, steps: int, period_s: float):
    """A robot stepping every period_s: one observation in, one action out."""
    results = []
    with PolicyClient(server.url) as client:
        client.reset(seed=11)
        for t in range(steps):
            tick = time.perf_counter()
            results.append(client.step(observation(t)))
            time.sleep(max(0.0, period_s - (time.perf_counter() - tick)))
    return results


@pytest.mark.parametrize("blend", ["replace", "crossfade"])
def test_served_prefetching_matches_the_in_process_runner(policy, blend):
    q, steps = 3, 3 * TA + 2
    runner = PolicyRunner(policy, prefetch=q, blend=blend)
    runner.reset(seed=11)
    expected = [runner.select_action(observation(t)) for t in range(steps)]
    # a step every 250 ms: each prefetched chunk (a few ms) is ready at the next step, as in-process
    with PolicyServer(PolicyService(policy, prefetch=q, blend=blend), port=0) as server:
        served = robot_loop(server, steps, 0.25)
    lags = [(t, r.lag) for t, r in enumerate(served) if r.predicted]
    assert [lag for _, lag in lags] == [0, 1, 1, 1], f"(step, lag) of each chunk: {lags}"
    np.testing.assert_allclose(np.stack([r.action for r in served]), np.stack(expected), atol=1e-6)
    assert [t for t, r in enumerate(served) if r.predicted] == [0, TA + 1, 2 * TA + 1, 3 * TA + 1]
    assert [r.lag for r in served if r.predicted] == [0, 1, 1, 1]
    assert all(r.waited_ms == 0.0 for r in served[1:])  # only the first step waits for the policy


def test_a_slow_policy_is_hidden_behind_the_queue_and_its_chunk_is_aligned(policy):
    """300 ms a chunk, a step every 50 ms: synchronous serving stalls the robot at every chunk;
    prefetching 6 steps ahead, the chunk arrives ~6 steps later and those actions are skipped."""
    q, steps, latency = 6, 4 * TA, 0.3
    with PolicyServer(PolicyService(policy, simulated_latency_s=latency), port=0) as server:
        plain = robot_loop(server, 2 * TA, 0.05)
    assert all(r.waited_ms >= latency * 1e3 for r in plain if r.predicted)
    with (
        PolicyServer(PolicyService(policy, prefetch=q, simulated_latency_s=latency), port=0) as server,
        RecordPredictions(policy) as rec,
    ):
        served = robot_loop(server, steps, 0.05)
    taken = [t for t, r in enumerate(served) if r.predicted]
    assert len(taken) == len(rec.sequences) >= 3
    for call, t in enumerate(taken[1:], start=1):
        lag = served[t].lag
        assert 300 / 50 - 1 <= lag <= q + 2  # the latency in steps (the loop's own time may add one)
        # the action at the takeover step is the chunk's action for that step: its index `lag`
        # past the window's newest observation
        sequence = rec.sequences[call][0].double().numpy()
        np.testing.assert_allclose(served[t].action, sequence[TO - 1 + lag], atol=1e-5)
    stalled = sum(r.waited_ms > 0 for r in served[1:])
    assert stalled <= len(taken)  # at most the odd step per chunk when the loop ran late


def test_the_cli_checks_prefetch_against_the_runs_horizon_before_loading(run_dir):  # noqa: F811 (a fixture)
    from moedp.cli import main as moedp

    with pytest.raises(
        SystemExit, match=r"--prefetch: prefetch must be an integer in \[0, 6\].*got 7"
    ) as refused:
        moedp(["serve", "--run", str(run_dir), "--prefetch", "7", "--port", "0"])
    assert refused.value.code == 2
    with pytest.raises(SystemExit, match="give --prefetch Q too"):
        moedp(["serve", "--run", str(run_dir), "--blend", "crossfade"])
