"""scripts/diagnose_control.py at toy size: one real demo, a tiny untrained MoE-DP, real
pick_two_cubes rollouts of two policy calls under the oracle."""

import importlib.util
import json
from pathlib import Path

import numpy as np

from moedp import sim
from moedp.demos.collect import collect
from moedp.skills.skill_map import skill_map_from_counts

import helpers

TASK = "pick_two_cubes"
NAMES = ["pick_green_cube", "place_green_cube", "pick_red_cube", "place_red_cube"]
SCRIPT = Path(__file__).parents[1] / "scripts" / "diagnose_control.py"


def load_script():
    spec = importlib.util.spec_from_file_location("diagnose_control", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_object_slots_give_the_gripper_distance_to_each_cube():
    diagnose = load_script()
    slots, movables = diagnose.object_slots(TASK)
    assert movables == ["green_cube", "red_cube"]
    assert diagnose.subtask_object("pick_red_cube", movables) == "red_cube"
    assert diagnose.subtask_object("close_drawer", movables) is None
    env = sim.make_env(TASK)
    try:
        obs, _ = env.reset(seed=3)
        for cube in movables:
            expected = np.linalg.norm(env.world.pos(cube) - obs["robot0_eef_pos"])
            assert abs(diagnose.to_eef(obs["object"], cube, slots) - expected) < 1e-6
    finally:
        env.close()


def test_nearest_is_zero_on_a_reference_row_and_the_true_minimum_elsewhere():
    diagnose = load_script()
    rng = np.random.default_rng(0)
    reference, queries = rng.normal(size=(300, 5)), rng.normal(size=(7, 5))
    brute = np.sqrt(((queries[:, None] - reference[None]) ** 2).sum(-1)).min(1)
    np.testing.assert_allclose(diagnose.nearest(queries, reference), brute, rtol=1e-6)
    np.testing.assert_allclose(diagnose.nearest(reference[:3], reference), 0.0, atol=1e-6)


def test_the_script_writes_a_diagnosis_of_both_orders(tmp_path):
    diagnose = load_script()
    data = tmp_path / "demos.hdf5"
    collect(TASK, 1, data, workers=1, progress=False)
    run = tmp_path / "run"
    helpers.untrained_policy(TASK, 4, inference_steps=2).save_pretrained(
        run / "checkpoints" / "latest" / "policy"
    )
    (run / "config.json").write_text(
        json.dumps(
            {
                "task": TASK,
                "method": "moe_dp",
                "policy": {"moe": {}},
                "eval": {"sampler": "ddim"},
                "data": {"dataset": str(data)},
            }
        )
    )
    counts = np.zeros((4, 4), dtype=np.int64)
    counts[[0, 1, 2, 3], [0, 1, 2, 3]] = 80
    counts[1, 0] = 20  # pick_green_cube: experts 0 (0.8) and 1 (0.2)
    skill_map_from_counts(counts, NAMES, task=TASK).save(run / "skill_map.json")
    assert (
        diagnose.main(
            [
                "--run",
                str(run),
                "--order",
                "red_cube,green_cube",
                "--order",
                "green_cube,red_cube",
                "--expert-choice",
                "shares",
                "--episodes",
                "1",
                "--max-episode-steps",
                "16",
            ]
        )
        == 0
    )
    out = run / "diagnosis"
    result = json.loads((out / "diagnosis.json").read_text())
    red_first, green_first = result["diagnoses"]
    assert red_first["order"] == ["pick_red_cube", "place_red_cube", "pick_green_cube", "place_green_cube"]
    for d, subtask, experts in ((red_first, "pick_red_cube", [2]), (green_first, "pick_green_cube", [0, 1])):
        calls = d["episodes"][0]["calls"]
        assert len(calls) == 2 and [c["step"] for c in calls] == [0, 8]
        assert all(c["commanded"] == subtask and c["object"] == subtask[5:] for c in calls)
        assert all(c["experts_used"] == experts for c in calls)  # the shares override, as forced
        for c in calls:
            assert 0 < c["eef_distance"] < 0.6
            # more dimensions cannot bring the nearest step closer; more steps cannot push it away
            assert (
                c["nn_input"] >= c["nn_object"] - 1e-6 and c["nn_object_any_subtask"] <= c["nn_object"] + 1e-6
            )
            assert c["nn_object"] >= max(c["nn_commanded_object"], c["nn_other_objects"]) - 1e-6
        assert d["matches_control_run"] is None  # no `moedp control` result to compare with
    table = (out / "table.md").read_text()
    assert (
        "| pick_red_cube > place_red_cube > pick_green_cube "
        "> place_green_cube | shares | 0/1 | pick_red_cube |" in table
    )
    assert (out / "distance-shares.png").stat().st_size > 1000
