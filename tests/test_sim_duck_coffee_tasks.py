"""Duck Place Drawer Close, Duck Place Bowl Transport and Coffee Preparation on real
robosuite/MuJoCo: the new objects and fixtures, the task specs, the scripted expert (subtasks
in order) and the disturbance (fires once, the expert recovers)."""

import numpy as np
import pytest

from moedp import sim
from moedp.sim.coffee_machine import CoffeeMachine
from moedp.sim.fixtures import Drawer
from moedp.sim.primitives import Swing
from moedp.sim.tableware import Bowl

from helpers import run_expert_episode

SUBTASKS = {
    "duck_place_drawer_close": ("pick_duck", "place_duck", "close_drawer"),
    "duck_place_bowl_transport": (
        "pick_duck",
        "place_duck",
        "pick_strawberry",
        "place_strawberry",
        "pick_bowl",
        "place_bowl",
    ),
    "coffee_preparation": (
        "pick_mug",
        "mug_on_tray",
        "open_lid",
        "open_drawer",
        "pick_pod",
        "pod_in_holder",
        "close_lid",
    ),
}
DISTURBANCES = {
    "duck_place_drawer_close": ("duck",),
    "duck_place_bowl_transport": ("duck", "strawberry"),
    "coffee_preparation": ("mug",),
}


@pytest.mark.parametrize("task", SUBTASKS)
def test_task_spec_is_registered_with_its_subtasks_and_disturbances(task):
    spec = sim.get_task(task)
    assert task in sim.TASK_NAMES
    assert spec.subtask_names == SUBTASKS[task]
    assert spec.disturbance_objects == DISTURBANCES[task]
    assert spec.horizon >= 500


def test_wrong_disturbance_object_is_refused():
    with pytest.raises(ValueError, match="strawberry"):
        sim.make_env("duck_place_bowl_transport", disturbance="bowl")
    with pytest.raises(ValueError, match="mug"):
        sim.make_env("coffee_preparation", disturbance="pod")


def test_swing_refuses_a_bad_turn():
    with pytest.raises(ValueError, match="turn"):
        Swing(
            "lid",
            lambda w: np.zeros(3),
            lambda w: np.zeros(3),
            turn=0,
            finished=lambda w: True,
            clearance=lambda w: 0.0,
        )


def test_drawer_close_scene_starts_with_the_drawer_open_and_observed():
    env = sim.make_env("duck_place_drawer_close")
    try:
        obs, info = env.reset(seed=0)
        world = env.world
        labels = [name for name, _ in env.object_layout]
        assert labels == [
            "bowl_pos",
            "bowl_quat",
            "bowl_to_robot0_eef_pos",
            "duck_pos",
            "duck_quat",
            "duck_to_robot0_eef_pos",
            "drawer_slide",
        ]
        assert obs["object"][-1] == pytest.approx(0.18, abs=1e-3)
        assert Drawer().opening(world) == pytest.approx(0.18, abs=1e-3)
        assert info["subtasks_done"] == [False, False, False]
        # duck and bowl stand upright on the table, the duck outside the bowl
        for name in ("duck", "bowl"):
            assert world.pos(name)[2] == pytest.approx(world.table_top, abs=0.003)
            assert world.rotation(name)[2, 2] > 0.999
        assert not Bowl().contains(world, world.pos("duck"))
        # the drawer stays open when left alone
        for _ in range(20):
            env.step(np.array([0, 0, 0, 0, 0, 0, -1.0]))
        assert Drawer().opening(world) == pytest.approx(0.18, abs=0.005)
    finally:
        env.close()


def test_bowl_geometry_follows_the_bowl():
    env = sim.make_env("duck_place_bowl_transport")
    try:
        env.reset(seed=0)
        world, bowl = env.world, Bowl()
        centre = world.pos("bowl")
        assert bowl.contains(world, centre + [0.0, 0.0, 0.02])
        assert not bowl.contains(world, centre + [0.0, 0.0, 0.08])  # above the rim
        assert not bowl.contains(world, centre + [0.09, 0.0, 0.02])  # outside the wall
        heading = bowl.rim_heading(world, towards=np.pi)
        assert abs(heading % (2 * np.pi / Bowl.PLATES) - world.yaw("bowl") % (2 * np.pi / Bowl.PLATES)) < 1e-6
        rim = bowl.rim_point(world, heading, depth=0.0)
        assert np.hypot(*(rim - centre)[:2]) == pytest.approx(Bowl.WALL_RADIUS)
        assert rim[2] == pytest.approx(bowl.rim_top_z(world))
    finally:
        env.close()


def test_coffee_scene_pod_in_closed_drawer_lid_closed_and_observed():
    env = sim.make_env("coffee_preparation")
    try:
        poses = []
        for seed in (0, 1):
            obs, info = env.reset(seed=seed)
            world, drawer = env.world, Drawer()
            labels = [name for name, _ in env.object_layout]
            assert labels[-2:] == ["coffee_machine_lid_hinge", "drawer_slide"]
            assert np.allclose(obs["object"][-2:], 0.0, atol=1e-6)
            assert drawer.contains(world, world.pos("pod"))
            assert not any(info["subtasks_done"])
            poses.append(world.pos("pod"))
        assert not np.allclose(poses[0], poses[1])  # the pod's spot in the drawer varies
        for _ in range(10):  # it lies still on the drawer floor
            env.step(np.array([0, 0, 0, 0, 0, 0, -1.0]))
        assert np.allclose(world.pos("pod"), poses[1], atol=2e-3)
    finally:
        env.close()


def test_coffee_machine_lid_turns_on_its_hinge_and_uncovers_the_holder():
    env = sim.make_env("coffee_preparation")
    try:
        env.reset(seed=0)
        world, machine = env.world, CoffeeMachine()
        closed_post = machine.post_point(world)
        radius = np.hypot(*(closed_post - machine.pin(world))[:2])
        dof = world.model.jnt_dofadr[world.model.joint(machine.joint).id]
        world.data.qfrc_applied[dof] = 0.2  # a gentle torque opens it up to its limit
        for _ in range(20):
            env.step(np.array([0, 0, 0, 0, 0, 0, -1.0]))
        world.data.qfrc_applied[dof] = 0.0
        opened = machine.lid_angle(world)
        assert opened == pytest.approx(CoffeeMachine.LID_MAX, abs=0.02)
        for _ in range(10):  # and it stays open
            env.step(np.array([0, 0, 0, 0, 0, 0, -1.0]))
        assert machine.lid_angle(world) == pytest.approx(opened, abs=0.02)
        # the post moved round the pin, to the machine's left (+y), at the same radius
        post = machine.post_point(world)
        assert np.hypot(*(post - machine.pin(world))[:2]) == pytest.approx(radius, abs=1e-6)
        assert post[1] > closed_post[1] + 0.05
        lid = world.model.body("coffee_machine_lid").id
        assert np.allclose(world.data.xpos[lid], machine.pin(world), atol=1e-9)
        # a point in the holder counts as in it, one above the walls does not
        assert machine.in_holder(world, machine.holder_point(world, 0.015))
        assert not machine.in_holder(world, machine.holder_point(world, 0.06))
        world.set_joint_qpos(machine.joint, 0.0)
        assert np.allclose(machine.post_point(world), closed_post, atol=1e-9)
    finally:
        env.close()


def assert_in_order(infos, n):
    done = np.array([i["subtasks_done"] for i in infos])
    assert infos[-1]["success"] and infos[-1]["subtask_name"] == "done", infos[-1]
    first = [int(np.argmax(done[:, k])) for k in range(n)]
    assert all(f > 0 for f in first), "no subtask may be done in the initial scene"
    assert first == sorted(first), f"subtasks first completed out of order: {first}"
    index = [i["subtask_index"] for i in infos]
    assert index == sorted(index), "a subtask came undone under the nominal expert"


@pytest.mark.slow
@pytest.mark.parametrize(
    "task", ["duck_place_drawer_close", "duck_place_bowl_transport", "coffee_preparation"]
)
def test_expert_completes_subtasks_in_order(task):
    infos, _, _ = run_expert_episode(task, seed=0)
    assert_in_order(infos, len(SUBTASKS[task]))


@pytest.mark.slow
@pytest.mark.parametrize(
    "task, obj",
    [
        ("duck_place_drawer_close", "duck"),
        ("duck_place_bowl_transport", "duck"),
        ("duck_place_bowl_transport", "strawberry"),
        ("coffee_preparation", "mug"),
    ],
)
def test_disturbance_fires_once_restores_the_pose_and_the_expert_recovers(task, obj):
    infos, initial, at_fire = run_expert_episode(task, seed=1, disturbance=obj)
    assert infos[-1]["disturbance"]["fired"] and len(at_fire) == 1
    assert infos[-1]["disturbance"]["object"] == obj
    pos, quat = at_fire[0]
    assert np.allclose(pos, initial[0], atol=1e-9) and np.allclose(quat, initial[1], atol=1e-9)
    fire_step = infos[-1]["disturbance"]["step"]
    assert infos[fire_step]["grasped_object"] is None  # teleported out of the hand
    pick = SUBTASKS[task].index(f"pick_{obj}")
    assert infos[fire_step - 1]["subtasks_done"][pick] and not infos[fire_step]["subtasks_done"][pick]
    assert infos[-1]["success"]  # the expert picked it up again and finished
