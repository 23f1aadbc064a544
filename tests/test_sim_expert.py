"""The scripted expert: subtasks fire in order, determinism, grasp detection."""

import numpy as np
import pytest

from moedp import sim


def run_expert(env, seed, max_steps):
    obs, info = env.reset(seed=seed)
    expert = env.make_expert(seed)
    infos, actions = [info], []
    for _ in range(max_steps):
        action = expert.act(obs, info)
        obs, _, terminated, truncated, info = env.step(action)
        actions.append(action)
        infos.append(info)
        if terminated or truncated:
            break
    return infos, np.array(actions)


@pytest.mark.parametrize("name", sim.TASK_NAMES)
def test_expert_fires_subtasks_in_order(name):
    env = sim.make_env(name, seed=0)
    try:
        infos, _ = run_expert(env, seed=0, max_steps=env.task.horizon)
    finally:
        env.close()
    done = np.array([i["subtasks_done"] for i in infos])
    assert infos[-1]["success"], f"{name}: expert failed, last info {infos[-1]}"
    assert done[-1].all()
    first_done = [int(np.argmax(done[:, k])) for k in range(done.shape[1])]
    assert all(0 < s for s in first_done), "no subtask may be done in the initial scene"
    assert first_done == sorted(first_done), f"{name}: subtasks completed out of order: {first_done}"
    assert [i["subtask_index"] for i in infos] == sorted(i["subtask_index"] for i in infos)


def test_same_seed_same_actions_other_seed_differs():
    env = sim.make_env("pick_two_cubes", seed=0)
    try:
        _, a = run_expert(env, seed=7, max_steps=40)
        _, b = run_expert(env, seed=7, max_steps=40)
        _, c = run_expert(env, seed=8, max_steps=40)
    finally:
        env.close()
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def test_grasp_check_agrees_with_robosuite():
    env = sim.make_env("pick_two_cubes", seed=0)
    try:
        obs, info = env.reset(seed=0)
        expert = env.make_expert(0)
        scene, world = env.scene, env.world
        agreed = grasped = 0
        for _ in range(120):
            obs, _, _, _, info = env.step(expert.act(obs, info))
            ours = world.is_grasped("green_cube")
            theirs = scene._check_grasp(scene.robots[0].gripper["right"], scene.movables["green_cube"])
            agreed += ours == theirs
            grasped += ours
    finally:
        env.close()
    assert grasped > 5, "the expert should have held the green cube within 120 steps"
    assert agreed == 120
