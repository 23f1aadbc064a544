"""`moedp.evaluation.loop` with real table_cleanup envs and a real, untrained, tiny DiffusionPolicy.

Episodes are cut to a few policy calls (max_steps); one worker pool serves most tests, since
spawning a worker (robosuite import + env build) is the expensive part.
"""

import json
import os
import signal

import numpy as np
import pytest

from moedp.cli import main
from moedp.demos.collect import episode_seed
from moedp.evaluation.loop import (
    EVAL_SEED_OFFSET,
    EvalError,
    conditions_for,
    disturbance_of,
    eval_env_spec,
    eval_seed,
    evaluate,
)
from moedp.evaluation.workers import EpisodeRunner, EpisodeStart, WorkerPool
from moedp.policy import DiffusionPolicy
from moedp.policy.moe import RouterOverride

import helpers

TASK = "table_cleanup"
NUM_EXPERTS = 4
TA = 8  # n_action_steps


def untrained_policy(moe: bool = True) -> DiffusionPolicy:
    return helpers.untrained_policy(TASK, NUM_EXPERTS if moe else None, inference_steps=4)


@pytest.fixture(scope="module")
def policy():
    return untrained_policy(moe=True)


@pytest.fixture(scope="module")
def pool(policy):
    with WorkerPool(eval_env_spec(policy, TASK), size=2) as workers:
        yield workers


def test_conditions_expand_and_bad_names_list_the_valid_ones():
    cubes = ["disturbed:red_cube", "disturbed:green_cube", "disturbed:blue_cube"]
    assert conditions_for(TASK, "nominal") == ["nominal"]
    assert conditions_for(TASK, "disturbed") == cubes
    assert conditions_for(TASK, "both") == ["nominal", *cubes]
    assert (
        disturbance_of(TASK, "disturbed:green_cube") == "green_cube"
        and disturbance_of(TASK, "nominal") is None
    )
    with pytest.raises(EvalError) as err:
        disturbance_of(TASK, "disturbed:hammer")
    assert all(name in str(err.value) for name in ["nominal", *cubes])
    with pytest.raises(EvalError, match="unknown condition 'all': expected nominal, disturbed"):
        conditions_for(TASK, "all")
    with pytest.raises(EvalError, match="unknown condition 'nominal:red_cube'"):
        evaluate(None, TASK, conditions=["nominal:red_cube"])


def test_eval_seeds_are_disjoint_from_demo_seeds_and_paired_across_conditions():
    eval_seeds = {eval_seed(s, k) for s in range(3) for k in range(200)}
    demo_seeds = {episode_seed(s, i) for s in range(3) for i in range(200)}
    assert len(eval_seeds) == 600 and not eval_seeds & demo_seeds
    assert min(eval_seeds) >= EVAL_SEED_OFFSET > max(demo_seeds)  # by construction, not by luck

    # paired: the same episode seed gives the same initial scene nominal and disturbed
    runner = EpisodeRunner(eval_env_spec(untrained_policy(), TASK))
    try:
        nominal = runner.reset(EpisodeStart(None, eval_seed(0, 3), max_steps=8)).obs[0]
        disturbed = runner.reset(EpisodeStart("blue_cube", eval_seed(0, 3), max_steps=8)).obs[0]
        other = runner.reset(EpisodeStart(None, eval_seed(0, 4), max_steps=8)).obs[0]
    finally:
        runner.close()
    for key in nominal:
        np.testing.assert_array_equal(nominal[key], disturbed[key])
    assert not np.array_equal(nominal["object"], other["object"])


def test_simulation_errors_and_instability_fail_the_episode_with_a_reason():
    import mujoco

    runner = EpisodeRunner(eval_env_spec(untrained_policy(), TASK))
    try:
        start = EpisodeStart(None, eval_seed(0, 0), max_steps=50)
        runner.reset(start)
        nan = np.full((TA, 7), np.nan)
        assert runner.step(nan).failure == "non-finite action"

        runner.reset(start)
        step = runner.env.step

        def blow_up(action, **kw):  # what MuJoCo does on divergence: warn, then reset the state
            out = step(action, **kw)
            runner.env.world.data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number += 1
            return out

        runner.env.step = blow_up
        reply = runner.step(np.zeros((TA, 7)))
        assert reply.done and reply.failure == "simulation unstable: MuJoCo warning mjWARN_BADQACC"
        assert reply.steps == 1

        runner.reset(start)
        runner.env.step = lambda action, **kw: (_ for _ in ()).throw(RuntimeError("mjData diverged"))
        reply = runner.step(np.zeros((TA, 7)))
        assert reply.failure == "simulation unstable: RuntimeError: mjData diverged"
        assert None not in runner.envs  # the broken env is dropped, the next reset rebuilds it
    finally:
        runner.close()


def test_an_image_worker_renders_only_the_observations_it_returns():
    """A chunk's reply holds its last n_obs_steps observations; the steps before them are not
    rendered, and the frames it returns are those of an env that rendered every step."""
    from moedp import sim
    from moedp.evaluation.workers import EnvSpec

    keys = ("robot0_eef_pos", "robot0_gripper_qpos", "agentview_image", "robot0_eye_in_hand_image")
    runner = EpisodeRunner(EnvSpec("pick_two_cubes", "image", keys, history=2))
    every_step = sim.make_env("pick_two_cubes", observations="image", seed=0)
    try:
        start = EpisodeStart(None, eval_seed(0, 0), max_steps=100)
        runner.reset(start)
        obs, _ = every_step.reset(seed=start.seed)
        renders = []
        render = runner.env._render
        runner.env._render = lambda *a, **kw: renders.append(a[0]) or render(*a, **kw)
        chunk = np.tile([0.3, -0.2, -0.3, 0, 0, 0, -1.0], (TA, 1))
        reply = runner.step(chunk)
        expected = [every_step.step(action)[0] for action in chunk][-2:]
        assert len(renders) == 2 * 2  # two steps, two cameras
        assert len(reply.obs) == 2 and reply.steps == TA and not reply.done
        for got, want in zip(reply.obs, expected):
            assert sorted(got) == sorted(keys)
            for key in keys:
                np.testing.assert_array_equal(got[key], want[key])
        assert not np.array_equal(reply.obs[0]["agentview_image"], obs["agentview_image"])  # it moved
    finally:
        runner.close()
        every_step.close()


@pytest.mark.slow
def test_eval_json_and_routing_npz_schema(policy, pool, tmp_path):
    conditions = ["nominal", "disturbed:red_cube"]
    result = evaluate(
        policy,
        TASK,
        episodes=2,
        conditions=conditions,
        pool=pool,
        sampler="ddim",
        num_inference_steps=3,
        max_steps=2 * TA + 3,
        video_dir=tmp_path / "videos",
        videos_per_condition=1,
        progress=False,
    )
    result.save(tmp_path / "out")
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["eval.json", "routing.npz"]
    report = json.loads((tmp_path / "out" / "eval.json").read_text())
    assert report["task"] == TASK and report["conditions"] == conditions
    assert report["subtask_names"][0] == "pick_red_cube"
    assert report["settings"]["sampler"] == "ddim" and report["settings"]["num_inference_steps"] == 3
    assert report["settings"]["precision"] == "fp32"  # the policy's arithmetic (policy/precision.py)
    assert report["settings"]["policy"] == {"moe": True, "num_experts": NUM_EXPERTS, "top_k": 2}
    for condition in conditions:
        summary = report["summary"][condition]
        assert set(summary) == {
            "success_rate",
            "episodes",
            "mean_steps",
            "mean_subtasks_completed",
            "disturbance_fired_rate",
            "recovered_rate",
            "failures",
        }
        assert summary["episodes"] == 2 and summary["success_rate"] == 0.0
        assert summary["mean_steps"] == 2 * TA + 3 and summary["failures"] == {"timeout": 2}
    episodes = report["episodes"]
    assert [(e["index"], e["condition"], e["episode"]) for e in episodes] == [
        (0, "nominal", 0),
        (1, "nominal", 1),
        (2, "disturbed:red_cube", 0),
        (3, "disturbed:red_cube", 1),
    ]
    assert episodes[0]["seed"] == episodes[2]["seed"] != episodes[1]["seed"]  # paired by episode number
    assert set(episodes[0]) >= {
        "index",
        "condition",
        "episode",
        "seed",
        "success",
        "steps",
        "subtasks_completed",
        "subtasks_done",
        "final_subtask_index",
        "disturbance_fired",
        "disturbance_step",
        "recovered",
        "failure",
        "policy_calls",
        "video",
        "seconds",
    }
    assert all(e["policy_calls"] == 3 and e["disturbance_fired"] is False for e in episodes)

    # videos: the first episode of each condition, complete files only
    videos = sorted(p.name for p in (tmp_path / "videos").iterdir())
    assert videos == ["disturbed-red_cube_ep000.mp4", "nominal_ep000.mp4"]
    assert episodes[0]["video"].endswith("nominal_ep000.mp4") and episodes[1]["video"] is None

    with np.load(tmp_path / "out" / "routing.npz") as routing:
        assert sorted(routing.files) == sorted(
            f"ep{i}_{name}"
            for i in range(4)
            for name in ("steps", "subtask", "probs", "indices", "weights", "overridden")
        )
        np.testing.assert_array_equal(routing["ep0_steps"], [0, TA, 2 * TA])
        assert routing["ep0_subtask"].tolist() == [0, 0, 0]
        probs = routing["ep1_probs"]
        assert probs.shape == (3, NUM_EXPERTS) and np.allclose(probs.sum(axis=1), 1, atol=1e-5)
        indices = routing["ep1_indices"]
        assert indices.shape == (3, 2) and ((indices >= 0) & (indices < NUM_EXPERTS)).all()
        np.testing.assert_array_equal(indices[:, 0], probs.argmax(axis=1))  # top-1 of the recorded probs
        assert routing["ep1_weights"].shape == (3, 2) and not routing["ep1_overridden"].any()


@pytest.mark.slow
def test_dp_policy_has_no_routing_arrays(pool, tmp_path):
    result = evaluate(untrained_policy(moe=False), TASK, episodes=1, pool=pool, max_steps=TA, progress=False)
    result.save(tmp_path)
    with np.load(tmp_path / "routing.npz") as routing:
        assert sorted(routing.files) == ["ep0_steps", "ep0_subtask"]
    assert json.loads((tmp_path / "eval.json").read_text())["settings"]["policy"]["moe"] is False


class KillWorker:
    """Controller that SIGKILLs worker 0 at its second policy call."""

    def __init__(self, pool):
        self.pool, self.calls = pool, 0

    def reset(self, env_index, info):
        pass

    def override(self, env_index, obs, info):
        if env_index == 0:
            self.calls += 1
            if self.calls == 2:
                os.kill(self.pool.pids[0], signal.SIGKILL)
        return None


@pytest.mark.slow
def test_killed_worker_fails_its_episode_and_the_rest_completes(policy, pool):
    restarts = pool.restarts
    result = evaluate(
        policy, TASK, episodes=3, pool=pool, max_steps=3 * TA, controller=KillWorker(pool), progress=False
    )
    failures = [e["failure"] for e in result.episodes]
    assert failures == ["worker crashed: killed by SIGKILL", "timeout", "timeout"]
    assert result.episodes[0]["steps"] == TA and result.episodes[0]["policy_calls"] == 2
    assert [e["steps"] for e in result.episodes[1:]] == [3 * TA, 3 * TA]  # episode 2 ran on the new worker
    assert result.summary["nominal"]["failures"] == {"worker crashed": 1, "timeout": 2}
    assert pool.restarts == restarts + 1 and result.timing["worker_restarts"] == 1


class RecordObservations:
    """Controller that overrides nothing and records the observation of every policy call."""

    def __init__(self):
        self.seen = {}

    def reset(self, env_index, info):
        pass

    def override(self, env_index, obs, info):
        self.seen[(info["episode_index"], info["step"])] = obs
        return None


def test_an_episode_runs_the_same_alone_or_beside_others(policy, pool):
    """Each episode draws its noise from its own generator (seeded with its reset seed), so its
    trajectory does not depend on the worker count. With one generator shared by the batch,
    episode 1's first chunk would differ between one worker (after episode 0) and two."""
    together, alone = RecordObservations(), RecordObservations()
    evaluate(policy, TASK, episodes=2, pool=pool, max_steps=2 * TA, controller=together, progress=False)
    evaluate(policy, TASK, episodes=2, workers=1, max_steps=2 * TA, controller=alone, progress=False)
    assert sorted(together.seen) == sorted(alone.seen) == [(e, s) for e in range(2) for s in (0, TA)]
    for key, obs in alone.seen.items():
        for name, value in obs.items():
            np.testing.assert_allclose(together.seen[key][name], value, atol=1e-6, err_msg=f"{key} {name}")
    assert not np.allclose(
        alone.seen[(1, TA)]["robot0_eef_pos"], alone.seen[(1, 0)]["robot0_eef_pos"], atol=1e-3
    )


class ForceExpert:
    """Controller that forces expert 3 in odd episodes and records what it was told."""

    def __init__(self):
        self.resets, self.episode_of = [], {}

    def reset(self, env_index, info):
        self.resets.append((info["episode_index"], info["condition"], info["subtask_index"]))
        self.episode_of[env_index] = info["episode_index"]

    def override(self, env_index, obs, info):
        assert set(obs) == {"robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object"}
        return RouterOverride.expert(3, NUM_EXPERTS) if self.episode_of[env_index] % 2 else None


@pytest.mark.slow
def test_controller_override_reaches_the_policy(policy, pool):
    controller = ForceExpert()
    result = evaluate(
        policy, TASK, episodes=2, pool=pool, max_steps=2 * TA, controller=controller, progress=False
    )
    assert sorted(controller.resets) == [(0, "nominal", 0), (1, "nominal", 0)]
    free, forced = (e["routing"] for e in result.episodes)
    assert not free["overridden"].any() and (free["indices"] >= 0).all()
    assert forced["overridden"].all()
    np.testing.assert_array_equal(forced["indices"], [[3], [3]])
    np.testing.assert_array_equal(forced["weights"], [[1.0], [1.0]])


def test_bad_options_are_named(policy):
    with pytest.raises(EvalError, match="episodes must be >= 1"):
        evaluate(policy, TASK, episodes=0)
    with pytest.raises(EvalError, match="sampler must be one of ddim, ddpm"):
        evaluate(policy, TASK, sampler="euler")
    with pytest.raises(EvalError, match="task: "):
        evaluate(policy, "no_such_task")
    with pytest.raises(EvalError, match="controller must have reset"):
        evaluate(policy, TASK, controller=object())


@pytest.mark.slow
def test_cli_evaluates_a_run_folder(policy, tmp_path, capsys):
    run = tmp_path / "runs" / "tiny"
    policy.save_pretrained(run / "checkpoints" / "best" / "policy")
    (run / "config.json").write_text(
        json.dumps(
            {"task": TASK, "eval": {"episodes": 1, "conditions": "nominal", "workers": 1, "sampler": "ddim"}}
        )
    )
    from helpers import exit_status

    status, err = exit_status(["eval", "--run", str(run), "--checkpoint", "latest"], capsys)
    assert status == 2 and "checkpoints in this run: best" in err
    assert main(["eval", "--run", str(run), "--max-episode-steps", str(TA)]) == 0
    report = json.loads((run / "eval" / "best-nominal" / "eval.json").read_text())
    assert report["summary"]["nominal"]["episodes"] == 1 and report["settings"]["workers"] == 1
    assert report["settings"]["sampler"] == "ddim" and report["episodes"][0]["steps"] == TA
    # another Ta than training's: that many actions per prediction, kept apart from RUN/eval
    status, err = exit_status(["eval", "--run", str(run), "--n-action-steps", "16"], capsys)
    assert status == 2 and "--n-action-steps: at most 15" in err
    assert main(["eval", "--run", str(run), "--max-episode-steps", str(TA), "--n-action-steps", "4"]) == 0
    report = json.loads((run / "inference" / "ta4-best-nominal" / "eval.json").read_text())
    assert report["settings"]["n_action_steps"] == 4 and report["episodes"][0]["policy_calls"] == TA // 4
    assert sorted(p.name for p in (run / "eval").iterdir()) == ["best-nominal"]
