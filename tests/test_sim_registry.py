"""Task registry, env construction and argument errors."""

import numpy as np
import pytest

from moedp import sim


def test_our_tasks_are_registered():
    assert {"table_cleanup", "pick_two_cubes"} <= set(sim.TASK_NAMES)
    assert len(set(sim.TASK_NAMES)) == len(sim.TASK_NAMES)


def test_unknown_task_lists_known_tasks():
    with pytest.raises(ValueError) as err:
        sim.get_task("no_such_task")
    for name in sim.TASK_NAMES:
        assert name in str(err.value)
    with pytest.raises(ValueError, match="table_cleanup"):
        sim.make_env("no_such_task")


def test_bad_disturbance_object_names_the_options():
    with pytest.raises(ValueError) as err:
        sim.make_env("pick_two_cubes", disturbance="blue_cube")
    assert "green_cube" in str(err.value) and "red_cube" in str(err.value)


def test_bad_observation_mode_names_the_options():
    with pytest.raises(ValueError, match="lowdim"):
        sim.make_env("table_cleanup", observations="rgbd")


@pytest.mark.parametrize("name", sim.TASK_NAMES)
def test_every_task_builds_and_steps(name):
    task = sim.get_task(name)
    assert task.subtask_names and task.horizon > 0
    env = sim.make_env(name, seed=0)
    try:
        obs, info = env.reset(seed=0)
        assert env.observation_space.contains(obs) or set(obs) == set(env.observation_space.spaces)
        assert obs["object"].shape == (sum(size for _, size in env.object_layout),)
        assert info["subtask_index"] == 0 and info["subtask_name"] == task.subtask_names[0]
        ranges = env.workspace_ranges()  # what untrained policies normalise with: the start lies inside it
        assert set(ranges) == {"robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object", "action"}
        for key in ("robot0_eef_pos", "robot0_gripper_qpos", "object"):
            assert np.all(ranges[key]["min"] <= obs[key]) and np.all(obs[key] <= ranges[key]["max"]), key
        assert ranges["action"]["min"].shape == env.action_space.shape
        assert info["disturbance"] == {"object": None, "fired": False, "step": None}
        obs, reward, terminated, truncated, info = env.step(np.zeros(7))
        assert not terminated and not truncated
        assert obs["robot0_eef_pos"].shape == (3,) and obs["robot0_gripper_qpos"].shape == (2,)
    finally:
        env.close()


def test_seed_controls_the_initial_scene():
    env = sim.make_env("table_cleanup", seed=0)
    try:
        a = env.reset(seed=3)[0]["object"]
        b = env.reset(seed=4)[0]["object"]
        c = env.reset(seed=3)[0]["object"]
    finally:
        env.close()
    np.testing.assert_array_equal(a, c)
    assert not np.allclose(a, b)


def test_state_roundtrip_and_env_args_rebuild():
    env = sim.make_env("pick_two_cubes", disturbance="red_cube", seed=1)
    try:
        env.reset(seed=1)
        state = env.get_state()
        before = env.step(np.full(7, 0.3))[0]
        env.set_state(state)
        after = env.step(np.full(7, 0.3))[0]
        # not bit-exact: the OSC controller and the solver warm start keep a little history
        np.testing.assert_allclose(before["object"], after["object"], atol=1e-5)
        np.testing.assert_allclose(before["robot0_eef_pos"], after["robot0_eef_pos"], atol=1e-5)
        args = env.env_args
    finally:
        env.close()
    import json

    json.dumps(args)
    twin = sim.make_env(**args)
    try:
        assert twin.env_args == args and twin.disturbance.object_name == "red_cube"
    finally:
        twin.close()
