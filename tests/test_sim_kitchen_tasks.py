"""Kitchen and Kitchen Cleanup on real robosuite/MuJoCo: the kitchenware (stove switch, pot,
serving board), the task specs, the scripted expert and the disturbance."""

import numpy as np
import pytest

from moedp import sim
from moedp.sim.env import TaskEnv
from moedp.sim.fixtures import Drawer
from moedp.sim.kitchenware import Pot, ServingBoard, Stove
from moedp.sim.primitives import Expert, Servo
from moedp.sim.task import Movable, Placement
from moedp.sim.tasks.kitchen import Kitchen

from helpers import run_expert_episode

SUBTASKS = {
    "kitchen": ("stove_on", "pot_on_stove", "bread_in_pot", "pot_served", "stove_off"),
    "kitchen_cleanup": ("open_drawer", "hammer_in_drawer", "close_drawer", "pot_on_cabinet"),
}
DISTURBANCES = {"kitchen": ("bread", "pot"), "kitchen_cleanup": ("hammer",)}


@pytest.fixture(scope="module")
def kitchen_env():
    env = sim.make_env("kitchen")
    yield env
    env.close()


@pytest.mark.parametrize("task", SUBTASKS)
def test_task_spec(task):
    spec = sim.get_task(task)
    assert task in sim.TASK_NAMES
    assert spec.subtask_names == SUBTASKS[task]
    assert spec.disturbance_objects == DISTURBANCES[task]
    assert spec.horizon >= 800


def test_kitchen_scene_and_observation(kitchen_env):
    obs, info = kitchen_env.reset(seed=0)
    world = kitchen_env.world
    # the switch's on/off state is in the policy's object vector, after the two movables
    assert [name for name, _ in kitchen_env.object_layout] == [
        "pot_pos",
        "pot_quat",
        "pot_to_robot0_eef_pos",
        "bread_pos",
        "bread_quat",
        "bread_to_robot0_eef_pos",
        "stove_switch",
    ]
    assert obs["object"].shape == (21,)
    assert obs["object"][-1] == pytest.approx(Stove.OFF_ANGLE, abs=1e-6)  # a reset leaves the stove off
    assert info["subtasks_done"] == [False] * 5 and info["subtask_name"] == "stove_on"
    # pot and bread stand on the table, upright, not on the stove or the board
    assert world.pos("pot")[2] == pytest.approx(world.table_top, abs=0.003)
    assert world.rotation("pot")[2, 2] > 0.999
    assert world.pos("bread")[2] == pytest.approx(world.table_top + 0.02, abs=0.003)
    assert not Stove().holds(world, "pot") and not ServingBoard().holds(world, "pot")
    assert not Pot().contains(world, world.pos("bread"))


def test_stove_switch_toggles_and_stays_where_it_is_pushed(kitchen_env):
    kitchen_env.reset(seed=0)
    world, stove = kitchen_env.world, Stove()
    dof = world.model.jnt_dofadr[world.model.joint(stove.joint).id]
    hold = np.array([0, 0, 0, 0, 0, 0, -1.0])
    assert stove.is_off(world) and not stove.is_on(world)
    world.data.qfrc_applied[dof] = 0.05  # press the "on" half
    for _ in range(10):
        kitchen_env.step(hold)
    world.data.qfrc_applied[dof] = 0.0
    assert stove.angle(world) == pytest.approx(Stove.ON_ANGLE, abs=0.01) and stove.is_on(world)
    for _ in range(20):  # let go: friction keeps it on
        kitchen_env.step(hold)
    assert stove.is_on(world)
    obs = kitchen_env.observe()
    assert obs["object"][-1] == pytest.approx(stove.angle(world))
    world.data.qfrc_applied[dof] = -0.05  # press the "off" half
    for _ in range(10):
        kitchen_env.step(hold)
    world.data.qfrc_applied[dof] = 0.0
    assert stove.is_off(world)


def test_pot_geometry_follows_its_pose(kitchen_env):
    kitchen_env.reset(seed=0)
    world, pot = kitchen_env.world, Pot()
    centre, heading = world.pos("pot"), pot.handle_heading(world)
    plus, minus = pot.handle_points(world)
    assert np.allclose((plus + minus) / 2, centre + [0, 0, Pot.HANDLE_Z], atol=1e-9)
    assert np.linalg.norm(plus[:2] - centre[:2]) == pytest.approx(Pot.GRASP_RADIUS)
    assert np.allclose(plus[:2] - centre[:2], Pot.GRASP_RADIUS * np.array([np.cos(heading), np.sin(heading)]))
    # the handles point left-right at reset; the right-hand one is the one towards -y
    assert pot.handle_point(world, (0, -1))[1] < centre[1] < pot.handle_point(world, (0, 1))[1]
    assert pot.contains(world, centre + [0, 0, 0.03])
    assert not pot.contains(world, centre + [0, 0, 0.08])  # above the rim
    assert not pot.contains(world, centre + [0.07, 0, 0.03])  # beside the wall


def test_pot_handle_takes_a_top_down_grasp():
    """The Panda's fingers close on a handle with both pads (a real grasp, not a push)."""
    env = sim.make_env("kitchen")
    try:
        env.reset(seed=0)
        world = env.world
        skill = env.make_expert(0).skills[1]  # carry the pot onto the stove
        world.set_joint_qpos(Stove().joint, Stove.ON_ANGLE)
        expert = Expert(world, [skill], Servo(env.controller_output_max), seed=0)
        lifted = False
        for _ in range(200):
            env.step(expert.act())
            if world.is_grasped("pot") and world.pos("pot")[2] > world.table_top + 0.03:
                lifted = True
                break
        assert lifted, "the expert could not lift the pot by its handle"
        assert world.rotation("pot")[2, 2] > 0.98  # carried about level
    finally:
        env.close()


def test_kitchen_cleanup_starts_with_the_pot_on_the_stove():
    env = sim.make_env("kitchen_cleanup")
    try:
        obs, info = env.reset(seed=3)
        world = env.world
        assert [name for name, _ in env.object_layout][-2:] == ["drawer_slide", "stove_switch"]
        assert Stove().holds(world, "pot", settled=False)
        assert world.pos("pot")[2] == pytest.approx(world.table_top + Stove.TOP_Z, abs=0.003)
        assert info["subtasks_done"] == [False] * 4
        # the opened drawer keeps clear of the stove and the pot: nothing moves when it opens all the way
        before = world.pos("pot")
        world.set_joint_qpos(Drawer().joint, Drawer.MAX_OPENING)
        for _ in range(5):
            env.step(np.array([0, 0, 0, 0, 0, 0, -1.0]))
        assert Drawer().opening(world) > 0.2
        assert np.allclose(world.pos("pot"), before, atol=0.004)
    finally:
        env.close()


def test_placing_on_an_unknown_fixture_is_refused():
    class PotOnNothing(Kitchen):
        name = "pot_on_nothing_test"

        def movables(self):
            return [Movable("pot", Kitchen.movables(self)[0].build, Placement((0, 0), (0, 0), on="shelf"))]

    with pytest.raises(ValueError, match="shelf"):
        TaskEnv(PotOnNothing())


@pytest.mark.parametrize("task,obj", [("kitchen", "hammer"), ("kitchen_cleanup", "pot")])
def test_wrong_disturbance_object_is_refused(task, obj):
    with pytest.raises(ValueError, match=DISTURBANCES[task][0]):
        sim.make_env(task, disturbance=obj)


@pytest.mark.slow
@pytest.mark.parametrize("task", SUBTASKS)
def test_expert_completes_subtasks_in_order(task):
    infos, _, _ = run_expert_episode(task, seed=0)
    assert infos[-1]["success"] and infos[-1]["subtask_name"] == "done"
    index = [i["subtask_index"] for i in infos]
    assert np.all(np.diff(index) >= 0), "a subtask came undone under the nominal expert"
    assert sorted(set(index)) == list(range(len(SUBTASKS[task]) + 1))
    assert len(infos) - 1 < sim.get_task(task).horizon * 0.8  # margin left in the horizon


@pytest.mark.slow
@pytest.mark.parametrize("task,obj", [(t, o) for t, objs in DISTURBANCES.items() for o in objs])
def test_disturbance_fires_once_restores_the_pose_and_the_expert_recovers(task, obj):
    infos, initial, at_fire = run_expert_episode(task, seed=0, disturbance=obj)
    assert infos[-1]["disturbance"]["fired"] and len(at_fire) == 1  # fired, on exactly one step
    assert infos[-1]["disturbance"]["object"] == obj
    pos, quat = at_fire[0]
    assert np.allclose(pos, initial[0], atol=1e-9) and np.allclose(quat, initial[1], atol=1e-9)
    fire_step = infos[-1]["disturbance"]["step"]
    assert infos[fire_step - 1]["grasped_object"] == obj  # it was in hand...
    assert infos[fire_step]["grasped_object"] is None  # ...and was teleported out of it
    assert infos[-1]["success"]  # the expert picked it up again and finished
