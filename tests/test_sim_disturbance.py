"""The disturbance protocol: fires once, after grasp + lift, restoring the initial pose."""

import numpy as np

from moedp import sim
from moedp.evaluation.records import recovered


def test_disturbance_resets_object_once_and_expert_recovers():
    env = sim.make_env("table_cleanup", disturbance="green_cube", seed=2)
    try:
        obs, info = env.reset(seed=2)
        initial_pos = env.world.pos("green_cube")
        initial_quat = env.world.quat("green_cube")
        expert = env.make_expert(2)
        fired_steps, picked_before = [], None
        done_steps = dict.fromkeys(env.task.subtask_names)
        for step in range(1, env.task.horizon + 1):
            prev = info
            obs, _, terminated, truncated, info = env.step(expert.act(obs, info))
            for name, done in zip(env.task.subtask_names, info["subtasks_done"]):
                done_steps[name] = done_steps[name] or (step if done else None)
            if info["disturbance"]["fired"] and not prev["disturbance"]["fired"]:
                # the moment it fired the cube is not placed: nothing recovered yet
                assert recovered(env.task, info["disturbance"], done_steps) is False
            if info["disturbance"]["fired"] and not prev["disturbance"]["fired"]:
                fired_steps.append(step)
                np.testing.assert_allclose(env.world.pos("green_cube"), initial_pos, atol=1e-9)
                np.testing.assert_allclose(env.world.quat("green_cube"), initial_quat, atol=1e-9)
                assert env.world.speed("green_cube") == 0.0
                assert info["grasped_object"] is None
                k = env.task.subtask_names.index("pick_green_cube")
                picked_before, picked_after = prev["subtasks_done"][k], info["subtasks_done"][k]
                assert picked_before and not picked_after, "the pick must regress when the cube is put back"
                assert info["disturbance"] == {"object": "green_cube", "fired": True, "step": step}
                # the object obs shows the reset too
                layout = [label for label, _ in env.object_layout]
                start = sum(size for label, size in env.object_layout[: layout.index("green_cube_pos")])
                np.testing.assert_allclose(obs["object"][start : start + 3], initial_pos, atol=1e-9)
            if terminated or truncated:
                break
    finally:
        env.close()
    assert len(fired_steps) == 1
    assert info["disturbance"]["step"] == fired_steps[0]
    assert info["success"], "the expert must re-pick the cube after the disturbance"
    assert env.task.placing_subtask("green_cube") == "place_green_cube"
    assert recovered(env.task, info["disturbance"], done_steps) is True


def test_disturbance_that_never_fires_is_reported():
    env = sim.make_env("pick_two_cubes", disturbance="red_cube", seed=0)
    try:
        env.reset(seed=0)
        for _ in range(10):
            _, _, _, _, info = env.step(np.zeros(7))
    finally:
        env.close()
    assert info["disturbance"] == {"object": "red_cube", "fired": False, "step": None}
    assert recovered(env.task, info["disturbance"], dict.fromkeys(env.task.subtask_names)) is None


def test_every_disturbance_object_has_the_subtask_that_places_it():
    for name in sim.TASK_NAMES:
        task = sim.get_task(name)
        for obj in task.disturbance_objects:
            placing = task.placing_subtask(obj)
            assert placing in task.subtask_names and not placing.startswith("pick_"), (name, obj, placing)
