"""Push and Press primitives on a tiny unregistered task: a block on a slide joint and
a spring-loaded button (Pull is exercised by the drawer tasks)."""

import numpy as np
from robosuite.models.objects import BoxObject

from moedp.sim import objects
from moedp.sim.env import TaskEnv
from moedp.sim.primitives import Expert, Press, Push, Servo
from moedp.sim.task import Fixture, Movable, Placement, Subtask, Task

HALF = 0.025


def slider(name):
    # slides along +y up to 10 cm; floats 2 mm above the table so only the push moves it
    joint = {
        "name": "slide",
        "type": "slide",
        "axis": "0 1 0",
        "range": "0 0.1",
        "limited": "true",
        "damping": "20",
    }
    return BoxObject(name=name, size=[HALF] * 3, rgba=objects.COLOURS["yellow"], joints=[joint])


def button(name):
    joint = {
        "name": "press",
        "type": "slide",
        "axis": "0 0 1",
        "range": "-0.015 0",
        "limited": "true",
        "stiffness": "200",
        "damping": "5",
    }
    return BoxObject(name=name, size=[0.02, 0.02, 0.01], rgba=objects.COLOURS["red"], joints=[joint])


class PushAndPress(Task):
    name = "push_and_press_test"
    horizon = 300

    def movables(self):
        return [
            Movable(
                "cube",
                lambda n: objects.cube(n, 0.02, objects.COLOURS["grey"]),
                Placement((0.15, 0.18), (0.2, 0.22)),
            )
        ]

    def fixtures(self):
        return [
            Fixture("slider", slider, (0.0, -0.12, HALF + 0.002)),
            Fixture("button", button, (0.1, 0.05, 0.01)),
        ]

    def build_subtasks(self):
        return [
            Subtask("push_slider", achieved=lambda w: w.joint_qpos("slider_slide") > 0.06),
            Subtask(
                "press_button", achieved=lambda w: w.joint_qpos("button_press") < -0.008, lost=lambda w: False
            ),
        ]

    def make_expert(self, world, seed, output_max):
        clearance = lambda w: w.table_top + 0.08  # noqa: E731
        face = lambda w: w.pos("slider") - np.array([0.0, HALF, 0.0])  # noqa: E731
        top = lambda w: w.pos("button") + np.array([0.0, 0.0, 0.01])  # noqa: E731
        skills = [
            Push(
                face,
                direction=(0, 1, 0),
                finished=lambda w: w.joint_qpos("slider_slide") > 0.07,
                clearance=clearance,
            ),
            Press(top, finished=lambda w: self.pressed(w), clearance=clearance),
        ]
        return Expert(world, skills, Servo(output_max), seed)

    def pressed(self, world):
        self._pressed = getattr(self, "_pressed", False) or world.joint_qpos("button_press") < -0.008
        return self._pressed


def test_push_and_press_reach_their_goals():
    env = TaskEnv(PushAndPress(), seed=0)
    try:
        assert [j for j, _ in env.object_layout[-2:]] == ["slider_slide", "button_press"]
        obs, info = env.reset(seed=0)
        expert = env.make_expert(0)
        for _ in range(env.task.horizon):
            obs, _, terminated, truncated, info = env.step(expert.act(obs, info))
            if terminated or truncated:
                break
    finally:
        env.close()
    assert info["success"], info
