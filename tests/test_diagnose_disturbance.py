"""scripts/diagnose_disturbance.py: what one fired episode's calls say about the gripper after the
disturbance (synthetic calls, so each outcome is known)."""

import importlib.util
from argparse import Namespace
from pathlib import Path

import numpy as np

SCRIPT = Path(__file__).parents[1] / "scripts" / "diagnose_disturbance.py"
TARGET = np.array([0.05, 0.18, 0.83])
CUBE = np.array([0.0, -0.1, 0.83])


def load_script():
    spec = importlib.util.spec_from_file_location("diagnose_disturbance", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def call(step, eef, gap, grasped=None, subtask=3):
    q = np.array([gap / 2, -gap / 2])
    return {
        "step": step,
        "obs": {"robot0_eef_pos": np.array(eef), "robot0_gripper_qpos": q},
        "subtask_index": subtask,
        "grasped": grasped,
    }


def figures(calls, place_done=None):
    diagnose = load_script()
    record = {
        "index": 0,
        "seed": 1,
        "success": place_done is not None,
        "disturbance_step": 100,
        "subtask_done_steps": {"pick_red_cube": 90, "place_red_cube": place_done},
    }
    context = {
        "place_subtask": "place_red_cube",
        "pick_index": 2,  # of pick_green_cube, place_green_cube, pick_red_cube, place_red_cube
        "target": TARGET,
        "slots": {},
        "skills": None,
        "policy": None,
        "demos": None,
    }
    args = Namespace(object="red_cube", target_radius=0.06, open_gap=0.06)
    return diagnose.episode_figures(record, calls, None, args, context)


def test_carrying_on_to_the_container_empty_then_coming_back_counts_as_a_late_regrasp(tmp_path):
    calls = [
        call(96, CUBE + [0, 0, 0.05], 0.04, "red_cube", subtask=3),  # lifted, before the disturbance
        call(104, CUBE + [0, 0, 0.05], 0.0),  # the cube is back on the table, the fingers close on air
        call(112, TARGET + [0.01, 0.0, 0.1], 0.0),  # over the container, holding nothing
        call(120, CUBE + [0, 0, 0.02], 0.08),  # back, fingers open
        call(128, CUBE, 0.04, "red_cube"),  # re-grasped
    ]
    out = figures(calls)
    assert out["outcome"] == "re-grasped" and out["steps_to_regrasp"] == 28
    assert out["to_target_empty"] and out["reopened"] and out["window_calls"] == 3
    assert out["trace_steps"] == [4, 12, 20, 28] and abs(out["trace_target_xy"][1] - 0.01) < 1e-9
    run = {"label": "toy", "successes": 0, "episodes": 1, "fired_episodes": [out]}
    load_script().plot_traces([run], tmp_path / "after.png", 0.06)
    assert (tmp_path / "after.png").read_bytes()[:4] == b"\x89PNG"


def test_staying_over_the_cube_with_closed_fingers_is_never_regrasped_and_never_at_the_target():
    calls = [call(s, CUBE + [0, 0, 0.05], 0.0) for s in (104, 112, 120)]
    out = figures(calls)
    assert out["outcome"] == "never re-grasped" and out["steps_to_regrasp"] is None
    assert not out["to_target_empty"] and not out["reopened"]


def test_a_place_after_the_disturbance_is_placed_again():
    calls = [call(104, CUBE + [0, 0, 0.05], 0.08), call(112, CUBE, 0.04, "red_cube")]
    out = figures(calls, place_done=180)
    assert out["outcome"] == "placed again" and out["steps_to_regrasp"] == 12
    assert figures(calls, place_done=95)["outcome"] == "re-grasped"  # a place before it fired does not count
