"""moedp.analysis: metrics with known answers, the skill map, `moedp analyze` on a tiny real run."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from moedp.analysis.demos import route_run_demos
from moedp.analysis.evaluations import episode_record
from moedp.analysis.metrics import (
    RoutingRecord,
    co_occurrence,
    mean_entropy,
    mutual_information,
    nmi,
    purity,
    summarize,
    utilisation,
)
from moedp.cli import main
from moedp.evaluation.loop import EvalResult
from moedp.skills.build import load_or_build_skill_map
from moedp.skills.skill_map import SkillMap, SkillMapError, skill_map_from_counts
from moedp.training.trainer import Trainer

from helpers import write_synthetic
from test_train import TINY, tiny_config

NUM_EXPERTS = 4


# --- metrics ----------------------------------------------------------------------------------------
def test_one_to_one_alignment_has_purity_and_nmi_one():
    subtask = np.repeat(np.arange(4), 50)
    counts = co_occurrence((subtask + 1) % 4, subtask, num_experts=4, num_subtasks=4)  # a permutation
    assert purity(counts) == 1.0 and nmi(counts) == pytest.approx(1.0)


def test_two_experts_per_subtask_keep_purity_but_lose_nmi():
    subtask = np.repeat([0, 1], 100)
    dominant = 2 * subtask + np.tile([0, 1], 100)  # each subtask split evenly over two experts
    counts = co_occurrence(dominant, subtask, 4, 2)
    # H(E) = ln 4, H(S) = I = ln 2  ->  NMI = ln 2 / ((ln 4 + ln 2) / 2) = 2/3
    assert purity(counts) == 1.0 and nmi(counts) == pytest.approx(2 / 3)


def test_independent_assignment_has_nmi_near_zero():
    rng = np.random.default_rng(0)
    counts = co_occurrence(rng.integers(0, 8, 200_000), rng.integers(0, 4, 200_000), 8, 4)
    assert nmi(counts) < 1e-3
    assert purity(counts) == pytest.approx(0.25, abs=0.01)  # the largest of 4 equal shares
    dominant = rng.integers(0, 8, 1000)
    record = RoutingRecord(np.eye(8)[dominant], dominant, rng.integers(0, 4, 1000))
    assert summarize(record, 4)["purity_chance"] == pytest.approx(0.25, abs=0.05)


def test_hand_computed_case():
    # expert 0: two calls in subtask 0; expert 1: one call in each subtask
    counts = co_occurrence([0, 0, 1, 1], [0, 0, 0, 1], 2, 2)
    assert counts.tolist() == [[2, 0], [1, 1]]
    assert purity(counts) == pytest.approx(3 / 4)
    mi = 0.5 * math.log(4 / 3) + 0.25 * math.log(2 / 3) + 0.25 * math.log(2)  # = 3/4 ln 4/3
    h_e, h_s = math.log(2), -(0.75 * math.log(0.75) + 0.25 * math.log(0.25))
    assert mutual_information(counts) == pytest.approx(mi)
    assert nmi(counts) == pytest.approx(mi / ((h_e + h_s) / 2))  # 0.3437
    assert nmi([[5, 0]]) == 1.0 and nmi([[5, 3]]) == 0.0  # constant both / constant expert


def test_utilisation_entropy_and_unlabelled_calls():
    probs = np.array([[1.0, 0, 0, 0], [0.25, 0.25, 0.25, 0.25], [0, 1.0, 0, 0]])
    assert mean_entropy(probs) == pytest.approx(math.log(4) / 3)
    assert utilisation([0, 0, 1, 3], 4).tolist() == [0.5, 0.25, 0.0, 0.25]
    record = RoutingRecord(probs, np.argmax(probs, axis=1), [0, 1, 2])  # 2 == "all done" for 2 subtasks
    summary = summarize(record, num_subtasks=2)
    assert summary["calls"] == 3 and summary["labelled_calls"] == 2
    assert summary["co_occurrence"] == [[1, 1], [0, 0], [0, 0], [0, 0]]
    assert summary["mean_entropy_normalised"] == pytest.approx(1 / 3)


def test_the_dominant_expert_of_an_overridden_call_is_the_forced_one():
    routing = {
        "probs": np.array([[0.7, 0.1, 0.1, 0.1], [0.7, 0.1, 0.1, 0.1]], dtype=np.float32),
        "indices": np.array([[0, 1], [3, -1]]),
        "weights": np.array([[0.7, 0.1], [1.0, 0.0]], dtype=np.float32),
        "subtask": np.array([0, 0]),
    }
    assert episode_record(routing).dominant.tolist() == [0, 3]


# --- skill map ----------------------------------------------------------------------------------------
def synthetic_record(rng, steps=400):
    """Two subtasks: subtask 0 is carried by expert 2, subtask 1 by expert 0 (10% noise)."""
    subtask = np.repeat([0, 1], steps // 2)
    owner = np.where(subtask == 0, 2, 0)
    noisy = rng.random(steps) < 0.1
    dominant = np.where(noisy, rng.integers(0, NUM_EXPERTS, steps), owner)
    logits = rng.normal(size=(steps, NUM_EXPERTS))
    logits[np.arange(steps), dominant] += 8
    probs = np.exp(logits) / np.exp(logits).sum(axis=1, keepdims=True)
    return RoutingRecord(probs, np.argmax(probs, axis=1), subtask)


def test_skill_map_finds_the_expert_of_each_subtask_and_round_trips(tmp_path):
    record = synthetic_record(np.random.default_rng(0))
    counts = co_occurrence(record.dominant, record.subtask, NUM_EXPERTS, 2)
    skills = skill_map_from_counts(counts, ["reach", "place"], share_threshold=0.1, task="t")
    assert skills.experts_for("reach") == [2] and skills.experts_for(1) == [0]
    assert skills.shares_for("reach")[2] > 0.9
    assert skills.phase_of(2) == "reach" and skills.phase_of(0) == "place"
    path = skills.save(tmp_path / "skill_map.json")
    assert SkillMap.load(path) == skills
    data = json.loads(path.read_text())
    assert data["format"] == "moedp-skill-map/1" and [s["name"] for s in data["subtasks"]] == [
        "reach",
        "place",
    ]
    assert len(data["experts"]) == NUM_EXPERTS
    with pytest.raises(SkillMapError, match="unknown subtask 'grasp'.*reach, place"):
        skills.experts_for("grasp")
    with pytest.raises(SkillMapError, match="format"):
        SkillMap.from_json('{"format": "other"}', source="x.json")


def test_skill_map_keeps_experts_above_the_threshold_and_always_one():
    counts = np.array([[6, 0], [3, 0], [1, 0], [0, 0]])
    skills = skill_map_from_counts(counts, ["a", "b"], share_threshold=0.2)
    assert skills.experts_for("a") == [0, 1] and skills.shares_for("a") == {0: 0.6, 1: 0.3}
    assert skill_map_from_counts(counts, ["a", "b"], share_threshold=0.9).experts_for("a") == [0]
    assert skills.experts_for("b") == [] and skills.subtask("b").calls == 0  # no demo step in b
    assert skills.phase_of(3) is None


# --- on a tiny real run --------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("analysis")
    dataset = write_synthetic(root / "demos.hdf5", lengths=(60, 50, 70))
    run = root / "moe"
    Trainer(tiny_config(dataset, ["optim.max_steps=20", f"policy.moe.num_experts={NUM_EXPERTS}"]), run).fit()
    return run


def fake_evaluation(out_dir, rng):
    """An eval folder in moedp.evaluation.records' schema, without a simulator: 2 conditions x 2 episodes."""
    episodes = []
    for condition in ("nominal", "disturbed:a_obj"):
        for k in range(2):
            calls = 6
            probs = rng.dirichlet(np.ones(NUM_EXPERTS), calls).astype(np.float32)
            indices = np.argsort(-probs, axis=1)[:, :2]
            routing = {
                "steps": np.arange(calls) * 8,
                "subtask": np.minimum(np.arange(calls) // 3, 1),
                "probs": probs,
                "indices": indices,
                "weights": np.take_along_axis(probs, indices, axis=1),
                "overridden": np.zeros(calls, bool),
            }
            fired = condition != "nominal"
            episodes.append(
                {
                    "index": len(episodes),
                    "condition": condition,
                    "episode": k,
                    "seed": k,
                    "success": k == 0,
                    "steps": 45,
                    "subtasks_completed": 1,
                    "subtasks_done": ["a"],
                    "final_subtask_index": 1,
                    "disturbance_fired": fired,
                    "disturbance_step": 20 if fired else None,
                    "failure": None if k == 0 else "timeout",
                    "policy_calls": calls,
                    "video": None,
                    "seconds": 1.0,
                    "routing": routing,
                }
            )
    result = EvalResult("synthetic", ["a", "b"], ["nominal", "disturbed:a_obj"], {"seed": 3}, episodes)
    result.save(out_dir)
    return out_dir


def test_demo_routing_uses_the_policy_router_on_every_step(tiny_run):
    from moedp.run_folder.loader import load_run_policy

    routing = route_run_demos(tiny_run)
    assert routing.probs.shape == (180, NUM_EXPERTS) and routing.checkpoint == "latest"
    assert routing.subtask.tolist()[:31] == [0] * 30 + [1]  # write_synthetic: subtask 1 from t = length // 2
    assert np.allclose(routing.probs.sum(axis=1), 1, atol=1e-5)
    policy, _ = load_run_policy(tiny_run)
    with torch.no_grad():  # step 5 of demo 0: the window is steps 4, 5
        window = {k: torch.from_numpy(v[None, 4:6]) for k, v in _demo0_obs(tiny_run).items()}
        _, info = policy.condition(window)
    assert np.allclose(routing.probs[5], info.probs[0, -1].numpy(), atol=1e-6)


def _demo0_obs(run):
    from moedp.data.hdf5 import read_demo

    config = json.loads((run / "config.json").read_text())
    obs = read_demo(config["data"]["dataset"], 0)["obs"]
    return {k: obs[k].astype(np.float32) for k in config["policy"]["encoder"]["lowdim"]}


def test_analyze_writes_metrics_figures_and_the_skill_map(tiny_run, tmp_path, capsys):
    eval_dir = fake_evaluation(tmp_path / "eval", np.random.default_rng(0))
    out = tmp_path / "analysis"
    assert (
        main(
            [
                "analyze",
                "--run",
                str(tiny_run),
                "--eval",
                str(eval_dir),
                "--out",
                str(out),
                "--timelines",
                "1",
            ]
        )
        == 0
    )
    analysis = json.loads((out / "analysis.json").read_text())
    assert analysis["format"] == "moedp-analysis/1" and analysis["num_experts"] == NUM_EXPERTS
    assert analysis["subtask_names"] == ["a", "b"] and analysis["demos"]["demos"] == 3
    metric_keys = {
        "calls",
        "labelled_calls",
        "utilisation",
        "experts_used",
        "mean_entropy",
        "mean_entropy_normalised",
        "co_occurrence",
        "purity",
        "purity_chance",
        "nmi",
    }
    assert metric_keys <= set(analysis["demos"])
    conditions = analysis["eval"]["conditions"]
    assert set(conditions) == {"nominal", "disturbed:a_obj"} and analysis["eval"]["seed"] == 3
    assert conditions["nominal"]["calls"] == 12 and conditions["nominal"]["success_rate"] == 0.5
    assert metric_keys <= set(conditions["disturbed:a_obj"])
    assert np.array(analysis["demos"]["co_occurrence"]).shape == (NUM_EXPERTS, 2)
    for name in [
        "timeline_demo_0.png",
        "timeline_nominal_ep0.png",
        "timeline_disturbed-a_obj_ep0.png",
        "co_occurrence_demos.png",
        "co_occurrence_nominal.png",
        "utilisation.png",
    ]:
        assert name in analysis["figures"] and (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    skills = SkillMap.load(tiny_run / "skill_map.json")
    assert SkillMap.load(out / "skill_map.json") == skills == load_or_build_skill_map(tiny_run)
    assert all(len(s.experts) >= 1 for s in skills.subtasks)
    assert "purity" in capsys.readouterr().out


def test_analyze_refuses_a_dp_run_and_names_missing_inputs(tmp_path, tiny_run, capsys):
    config = json.loads((tiny_run / "config.json").read_text())
    dp = tmp_path / "dp"
    Trainer(tiny_config(config["data"]["dataset"], ["optim.max_steps=2", "method=dp"]), dp).fit()
    from helpers import exit_status

    status, err = exit_status(["analyze", "--run", str(dp)], capsys)
    assert status == 2 and "a dp run has no router to analyse" in err
    status, err = exit_status(["analyze", "--run", str(tmp_path / "nothing")], capsys)
    assert status == 2 and "no such folder" in err
    status, err = exit_status(
        ["analyze", "--run", str(tiny_run), "--eval", str(tmp_path), "--out", str(tmp_path / "a")], capsys
    )
    assert status == 2 and "no eval.json" in err


@pytest.mark.slow
def test_overlay_video_pairs_nominal_and_disturbed_episodes(tmp_path):
    from moedp.analysis.overlay import overlay_videos, read_frames

    from test_evaluate import untrained_policy

    videos = overlay_videos(
        untrained_policy(), "table_cleanup", tmp_path, episodes=1, max_steps=16, progress=False
    )
    assert len(videos) == 1 and videos[0]["disturbed"]["condition"] == "disturbed:red_cube"
    frames = read_frames(videos[0]["video"])
    assert len(frames) == 17  # the reset frame and one per step
    assert frames[0].shape[1] > 2 * 256  # two panels side by side
    assert not (tmp_path / ".overlay_raw").exists()


def test_analyze_option_errors_name_the_option(tiny_run, tmp_path, capsys):
    base = ["analyze", "--run", str(tiny_run), "--out", str(tmp_path)]
    from helpers import exit_status

    status, err = exit_status([*base, "--share-threshold", "1.5"], capsys)
    assert status == 2 and "--share-threshold: must be in [0, 1]" in err
    status, err = exit_status([*base, "--video", "--video-condition", "nominal"], capsys)
    assert status == 2 and "--video-condition 'nominal': expected a disturbed condition" in err


def test_analyze_a_mimicgen_run_uses_its_term_signals(tmp_path, capsys):
    from external_formats import MIMICGEN_SIGNALS, mimicgen_labels, write_mimicgen_hdf5

    lengths = (40, 36, 44, 48, 32)
    dataset = write_mimicgen_hdf5(tmp_path / "stack_three_d0.hdf5", lengths=lengths, valid=("demo_3",))
    run = tmp_path / "run"
    sets = [
        *TINY,
        "optim.max_steps=20",
        "log.tensorboard=false",
        f"policy.moe.num_experts={NUM_EXPERTS}",
        "data.filter_key=auto",
    ]
    assert (
        main(["train", "--dataset", dataset, "--out", str(run), *[a for s in sets for a in ("--set", s)]])
        == 0
    )
    capsys.readouterr()
    assert main(["analyze", "--run", str(run), "--timelines", "1"]) == 0
    out = capsys.readouterr().out
    assert "warning" not in out
    analysis = json.loads((run / "analysis" / "analysis.json").read_text())
    assert analysis["subtask_names"] == [*MIMICGEN_SIGNALS, "final"]
    assert (
        analysis["demos"]["demos"] == 5
    )  # the training demos (mask/train) and the validation one (mask/valid)
    expected = np.bincount(np.concatenate([mimicgen_labels(n) for n in lengths]), minlength=4)
    assert np.array(analysis["demos"]["co_occurrence"]).sum(0).tolist() == expected.tolist()
    skills = SkillMap.load(run / "skill_map.json")
    assert [s.name for s in skills.subtasks] == [*MIMICGEN_SIGNALS, "final"]


def test_analyze_finds_a_run_whose_dataset_path_was_relative(tiny_run, tmp_path, monkeypatch, capsys):
    config = json.loads((tiny_run / "config.json").read_text())
    assert Path(config["data"]["dataset"]).is_absolute()  # train stores it absolute
    monkeypatch.chdir(tmp_path)  # analyze from another folder than train ran in
    assert main(["analyze", "--run", str(tiny_run), "--out", str(tmp_path / "a"), "--timelines", "0"]) == 0
