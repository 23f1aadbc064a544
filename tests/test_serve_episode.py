"""A robot loop that follows docs/robot.md, over a real WebSocket and a real robosuite env, gives
the policy exactly the observation windows (and gets the actions) that `moedp eval` does."""

import numpy as np
import pytest

from moedp import sim
from moedp.evaluation.loop import eval_seed, evaluate
from moedp.serve.client import PolicyClient
from moedp.serve.server import PolicyServer, PolicyService

import helpers
from helpers import RecordPredictions

TASK = "table_cleanup"
TA = 8
STEPS = 3 * TA  # three predictions: at steps 0, Ta and 2 Ta


@pytest.fixture(scope="module")
def policy():
    return helpers.untrained_policy(TASK, 4, inference_steps=4)


def robot_episode(policy, seed: int, method: str) -> RecordPredictions:
    """The documented client loop on a simulated robot: reset(seed), then one observation in and
    one action out per step (`step`), or the older one `act` per chunk."""
    env = sim.make_env(TASK, observations="lowdim", seed=0)
    keys = list(policy.config.encoder.lowdim)
    try:
        with (
            PolicyServer(PolicyService(policy), port=0) as server,
            PolicyClient(server.url) as client,
            RecordPredictions(policy) as rec,
        ):
            client.reset(seed=seed)
            obs, _ = env.reset(seed=seed)
            t = 0
            while t < STEPS:
                if method == "step":
                    result = client.step({k: obs[k] for k in keys})
                    assert result.predicted == (t % TA == 0) and result.queued == (TA - 1 - t % TA)
                    obs, *_ = env.step(result.action)
                    t += 1
                else:
                    for action in client.act({k: obs[k] for k in keys}).action:
                        obs, *_ = env.step(action)
                        t += 1
    finally:
        env.close()
    return rec


def test_a_client_following_docs_robot_md_gets_what_moedp_eval_gives(policy):
    seed = eval_seed(0, 0)
    with RecordPredictions(policy) as in_eval:
        evaluate(policy, TASK, episodes=1, workers=1, max_steps=STEPS, seed=0, progress=False)
    served = robot_episode(policy, seed, "step")
    assert len(served.windows) == len(in_eval.windows) == 3
    for call, (a, b) in enumerate(zip(served.windows, in_eval.windows)):
        for key in a:
            np.testing.assert_array_equal(a[key].numpy(), b[key].numpy(), err_msg=f"call {call}, {key}")
        np.testing.assert_array_equal(served.actions[call].numpy(), in_eval.actions[call].numpy())
    # the window is (t-1, t): the step before the prediction is in it, not the one Ta steps back
    eef = in_eval.windows[1]["robot0_eef_pos"][0]
    assert not np.array_equal(eef[0].numpy(), in_eval.windows[0]["robot0_eef_pos"][0, -1].numpy())

    # one `act` per chunk (the chunk method) sees (t-Ta, t) instead
    chunked = robot_episode(policy, seed, "act")
    np.testing.assert_array_equal(
        chunked.windows[1]["robot0_eef_pos"][0, 0].numpy(),
        in_eval.windows[0]["robot0_eef_pos"][0, -1].numpy(),
    )
