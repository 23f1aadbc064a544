"""Hammer Cleanup and Mug Cleanup on real robosuite/MuJoCo: the drawer fixture, the task
specs, the scripted expert and the disturbance."""

import numpy as np
import pytest

from moedp import sim
from moedp.sim.fixtures import Drawer

from helpers import run_expert_episode

TASKS = {"hammer_cleanup": "hammer", "mug_cleanup": "mug"}  # task -> its object
SUBTASKS = {
    "hammer_cleanup": ("open_drawer", "hammer_in_drawer", "close_drawer"),
    "mug_cleanup": ("open_drawer", "mug_in_drawer", "close_drawer"),
}


@pytest.fixture(scope="module")
def hammer_env():
    env = sim.make_env("hammer_cleanup")
    yield env
    env.close()


@pytest.mark.parametrize("task", TASKS)
def test_task_spec(task):
    spec = sim.get_task(task)
    assert task in sim.TASK_NAMES
    assert spec.subtask_names == SUBTASKS[task]
    assert spec.disturbance_objects == (TASKS[task],)
    assert spec.horizon >= 500


def test_scene_builds_in_its_initial_state(hammer_env):
    obs, info = hammer_env.reset(seed=0)
    world = hammer_env.world
    # the drawer's slide is observed with the hammer's pose
    assert [name for name, _ in hammer_env.object_layout] == [
        "hammer_pos",
        "hammer_quat",
        "hammer_to_robot0_eef_pos",
        "drawer_slide",
    ]
    assert obs["object"].shape == (11,) and obs["object"][-1] == pytest.approx(0.0, abs=1e-6)
    assert info["subtasks_done"] == [False, False, False] and not info["success"]
    assert info["subtask_name"] == "open_drawer"
    # the hammer lies flat on the table, outside the drawer
    pos = world.pos("hammer")
    assert pos[2] == pytest.approx(world.table_top + 0.02, abs=0.003)
    assert abs(world.rotation("hammer")[2, 2] - 1.0) < 1e-3
    assert not Drawer().contains(world, pos)


def test_placements_vary_with_the_seed(hammer_env):
    poses = []
    for seed in (0, 1, 0):
        hammer_env.reset(seed=seed)
        poses.append(hammer_env.world.pos("hammer"))
    assert np.allclose(poses[0], poses[2]) and not np.allclose(poses[0], poses[1])


def test_drawer_slides_open_stays_put_and_stops_at_its_limit(hammer_env):
    hammer_env.reset(seed=0)
    world, drawer = hammer_env.world, Drawer()
    dof = world.model.jnt_dofadr[world.model.joint(drawer.joint).id]
    hold = np.array([0, 0, 0, 0, 0, 0, -1.0])
    data = world.data

    data.qfrc_applied[dof] = 3.0  # a gentle pull along the slide opens it
    for _ in range(10):
        hammer_env.step(hold)
    opened = drawer.opening(world)
    assert 0.02 < opened < Drawer.MAX_OPENING
    data.qfrc_applied[dof] = 0.0  # let go: damping and friction hold it where it is
    for _ in range(20):
        hammer_env.step(hold)
    assert drawer.opening(world) == pytest.approx(opened, abs=0.03)
    data.qfrc_applied[dof] = 50.0  # a hard pull ends at the joint limit
    for _ in range(20):
        hammer_env.step(hold)
    assert drawer.opening(world) == pytest.approx(Drawer.MAX_OPENING, abs=0.005)
    data.qfrc_applied[dof] = -50.0  # and pushing closes it again
    for _ in range(30):
        hammer_env.step(hold)
    data.qfrc_applied[dof] = 0.0
    assert drawer.opening(world) == pytest.approx(0.0, abs=0.003)


def test_drawer_geometry_follows_the_opening(hammer_env):
    hammer_env.reset(seed=0)
    world, drawer = hammer_env.world, Drawer()
    out = drawer.open_direction(world)
    assert np.allclose(out, [-1, 0, 0], atol=1e-6)  # the drawer faces the robot
    closed_handle = drawer.handle_point(world)
    assert drawer.uncovered_length(world) == 0.0
    world.set_joint_qpos(drawer.joint, 0.18)
    assert np.allclose(drawer.handle_point(world), closed_handle + 0.18 * out)
    assert drawer.uncovered_length(world) == pytest.approx(0.177)
    drop = drawer.drop_point(world)
    assert drawer.contains(world, drop + [0, 0, 0.02])
    assert not drawer.contains(world, drop + [0, 0, 0.1])  # above the walls: not in yet


def test_wrong_disturbance_object_is_refused():
    with pytest.raises(ValueError, match="hammer"):
        sim.make_env("hammer_cleanup", disturbance="mug")


@pytest.mark.slow
@pytest.mark.parametrize("task", TASKS)
def test_expert_completes_subtasks_in_order(task):
    infos, _, _, openings = run_expert_episode(task, seed=0, probe=lambda env: Drawer().opening(env.world))
    openings = np.array(openings)
    assert infos[-1]["success"] and infos[-1]["subtask_name"] == "done"
    index = [i["subtask_index"] for i in infos]
    assert np.all(np.diff(index) >= 0), "a subtask came undone under the nominal expert"
    assert sorted(set(index)) == [0, 1, 2, 3]
    # the drawer really opened far enough for the object and ended closed
    assert openings.max() > 0.15 and openings[-1] < 0.01
    first_open = index.index(1)
    assert openings[first_open] >= 0.15


@pytest.mark.slow
@pytest.mark.parametrize("task", TASKS)
def test_disturbance_fires_once_restores_the_pose_and_the_expert_recovers(task):
    obj = TASKS[task]
    infos, initial, at_fire = run_expert_episode(task, seed=0, disturbance=obj)
    fired = [i["disturbance"]["fired"] for i in infos]
    assert fired[-1] and len(at_fire) == 1  # fired, on exactly one step
    assert infos[-1]["disturbance"]["object"] == obj
    pos, quat = at_fire[0]
    assert np.allclose(pos, initial[0], atol=1e-9) and np.allclose(quat, initial[1], atol=1e-9)
    fire_step = infos[-1]["disturbance"]["step"]
    assert infos[fire_step]["grasped_object"] is None  # teleported out of the hand
    assert infos[-1]["success"]  # the expert picked it up again and finished
