"""`moedp report`: tables from run folders laid out as `moedp train` / `eval` / `control` write them."""

import json
import subprocess
import sys

import pytest

from moedp.cli import main as moedp
from moedp.report.automoe import automoe_markdown, read_automoe
from moedp.report.page import split_notes
from moedp.report.runs import ReportError, aux_variant, find
from moedp.report.tables import (
    ablation_markdown,
    ablation_skills_markdown,
    cell,
    control_markdown,
    headline_markdown,
    metrics_measured,
    parameters_markdown,
    recovery_markdown,
    table1_markdown,
)

TASK = "table_cleanup"
MOE = {"num_experts": 16, "top_k": 2, "load_balance_weight": 0.1, "entropy_weight": 0.01}


def write_run(root, folder, seed, evals, moe=MOE, task=TASK, episodes=50, wall=600.0, **config_keys):
    """evals: {eval folder name: {condition: success rate}}; folder: the method, or moe_dp_<variant>"""
    run = root / task / folder / f"seed{seed}"
    method = "moe_dp" if folder.startswith("moe_dp") else folder
    run.mkdir(parents=True)
    policy = {
        "moe": moe if method == "moe_dp" else None,
        "encoder": {"cameras": [], "lowdim": {"object": 6}},
        "denoiser": "mlp",
        "mlp": {"hidden_dim": 16, "num_blocks": 1, "step_embed_dim": 8},
    }
    if method.startswith("dp_mlp"):
        policy["dense"] = {"hidden_factor": 4 if method == "dp_mlp" else 32}
    config = {"task": task, "method": method, "preset": "cpu_lowdim", "seed": seed, "policy": policy}
    config.update(config_keys)
    (run / "config.json").write_text(json.dumps(config))
    (run / "summary.json").write_text(json.dumps({"step": 9500, "total_steps": 9500, "wall_seconds": wall}))
    (run / "metrics.jsonl").write_text(
        "\n".join(json.dumps({"step": s, "train/diffusion_loss": 1.0 / s}) for s in (50, 100, 150)) + "\n"
    )
    for name, rates in evals.items():
        folder = run / "eval" / name
        folder.mkdir(parents=True)
        summary = {c: {"success_rate": r, "episodes": episodes} for c, r in rates.items()}
        (folder / "eval.json").write_text(json.dumps({"task": task, "summary": summary}))
    return run


def test_aux_variant_names_the_loss_combination():
    assert aux_variant(None) == "dp"
    assert aux_variant(MOE) == "LE"
    assert aux_variant({**MOE, "entropy_weight": 0}) == "L"
    assert aux_variant({**MOE, "load_balance_weight": 0}) == "E"
    assert aux_variant({**MOE, "load_balance_weight": 0, "entropy_weight": 0.0}) == "N"


def test_max_is_over_all_evaluations_and_last_is_the_final_one(tmp_path):
    # epoch_0010 sorts after epoch_0005 by number, and "final" after both
    write_run(
        tmp_path,
        "moe_dp",
        0,
        {"epoch_0010": {"nominal": 0.9}, "epoch_0005": {"nominal": 0.5}, "final": {"nominal": 0.7}},
    )
    (run,), _ = find([tmp_path])
    assert [e.name for e in run.evaluations] == ["epoch_0005", "epoch_0010", "final"]
    assert run.max_success("nominal") == 0.9 and run.last_success("nominal") == 0.7
    assert run.wall_seconds == 600.0 and run.losses[0] == (50, 0.02)


def test_snapshot_evaluations_sort_before_final_and_a_best_cell_names_its_own_episodes(tmp_path):
    evals = {"step_15000-nominal": {"nominal": 0.9}, "step_5000-nominal": {"nominal": 0.1}}
    run = write_run(tmp_path, "moe_dp", 0, {**evals, "final": {"nominal": 0.8}})
    summary = {"nominal": {"success_rate": 0.9, "episodes": 20}}  # the snapshot had 20 episodes
    snapshot = run / "eval" / "step_15000-nominal" / "eval.json"
    snapshot.write_text(json.dumps({"task": TASK, "summary": summary}))
    (found,), _ = find([tmp_path])
    assert [e.name for e in found.evaluations] == ["step_5000-nominal", "step_15000-nominal", "final"]
    assert found.last_success("nominal") == 0.8
    assert cell([found], "nominal", "max").text() == "90.0 (1×20)"
    assert cell([found], "nominal", "last").text() == "80.0 (1×50)"


def test_one_preset_trained_two_ways_gets_a_table_each_labelled_with_precision_and_steps(tmp_path):
    fp32 = {"optim": {"max_steps": 28000, "num_epochs": 1000}}  # before `precision` existed: float32
    bf16 = {"optim": {"max_steps": 56000, "num_epochs": 1000}, "precision": "bf16"}
    write_run(tmp_path / "a", "dp", 0, {"final": {"nominal": 0.2}}, **fp32)
    write_run(tmp_path / "a", "moe_dp", 0, {"final": {"nominal": 0.9}}, **fp32)
    write_run(tmp_path / "b", "dp", 0, {"final": {"nominal": 0.8}}, **bf16)
    write_run(tmp_path / "b", "moe_dp", 0, {"final": {"nominal": 0.7}}, **bf16)
    runs, _ = find([tmp_path])
    recipes = ["cpu_lowdim (bf16, 56k steps)"] * 2 + ["cpu_lowdim (fp32, 28k steps)"] * 2
    assert sorted(r.recipe for r in runs) == recipes
    text = "\n".join(table1_markdown(runs, "last"))
    old, new = text.split("**cpu_lowdim (fp32, 28k steps)**")
    assert "**cpu_lowdim (bf16, 56k steps)**" in old and "| 80.0 (1×50) | 70.0 (1×50) |" in old
    assert "| 20.0 (1×50) | 90.0 (1×50) |" in new  # not averaged with the bf16 runs


def test_headline_scopes_are_per_recipe_an_ablation_of_one_is_no_row_of_the_other(tmp_path):
    fp32 = {"optim": {"max_steps": 28000}}
    bf16 = {"optim": {"max_steps": 56000}, "precision": "bf16"}
    none = {**MOE, "load_balance_weight": 0, "entropy_weight": 0}
    for root, keys in (("a", fp32), ("b", bf16)):
        write_run(tmp_path / root, "dp", 0, {"final": {"nominal": 0.2}}, **keys)
        write_run(tmp_path / root, "moe_dp", 0, {"final": {"nominal": 0.6}}, **keys)
    write_run(tmp_path / "a_none", "moe_dp", 0, {"final": {"nominal": 0.4}}, moe=none, **fp32)
    lines = headline_markdown(find([tmp_path])[0])
    assert any(
        line.startswith("| cpu_lowdim (fp32, 28k steps): ablation tasks (table_cleanup)") for line in lines
    )
    assert any(line.startswith("| cpu_lowdim (bf16, 56k steps): simulation tasks") for line in lines)
    assert not any(line.startswith("| cpu_lowdim (bf16, 56k steps): ablation") for line in lines)


def test_automoe_table2_rows_are_runs_of_the_searched_runs_recipe(tmp_path):
    write_run(tmp_path / "runs", "moe_dp", 0, {"final": {"nominal": 0.5}})
    longer = {"optim": {"max_steps": 56000}, "precision": "bf16"}
    write_run(tmp_path / "runs_56k", "moe_dp", 0, {"final": {"nominal": 0.9}}, **longer)
    chosen = {**MOE, "num_experts": 8}
    write_run(tmp_path / "automoe" / "chosen", "moe_dp", 0, {"final": {"nominal": 0.7}}, moe=chosen)
    reference, _ = find([tmp_path / "runs", tmp_path / "runs_56k"])
    text = automoe_markdown(reference, read_automoe([tmp_path / "automoe"]))
    row = next(line for line in text if line.startswith("| paper Table 2"))
    assert "50.0 (1×50)" in row and "90.0" not in row  # not the 56k run: trained another way


def test_the_paper_metric_gets_its_own_table_only_where_a_run_was_evaluated_twice(tmp_path):
    write_run(tmp_path, "dp", 0, {"final": {"nominal": 0.5}})
    write_run(tmp_path, "moe_dp", 0, {"final": {"nominal": 0.7}})
    runs, _ = find([tmp_path])
    assert metrics_measured(runs) == ("last",)
    write_run(tmp_path, "moe_dp", 1, {"epoch_0005": {"nominal": 0.9}, "final": {"nominal": 0.7}})
    runs, _ = find([tmp_path])
    assert metrics_measured(runs) == ("max", "last")
    assert "(the paper's metric: best evaluation during training)" in table1_markdown(runs, "max")[0]


def test_cells_average_over_seeds_and_name_what_is_behind_them(tmp_path):
    write_run(tmp_path, "dp", 0, {"final": {"nominal": 0.8, "disturbed:red_cube": 0.0}})
    write_run(tmp_path, "dp", 1, {"final": {"nominal": 1.0, "disturbed:red_cube": 0.2}})
    write_run(tmp_path, "moe_dp", 0, {"final": {"nominal": 0.9, "disturbed:red_cube": 0.6}})
    runs, _ = find([tmp_path])
    dp = [r for r in runs if r.variant == "dp"]
    assert cell(dp, "nominal", "max").text() == "90.0 ± 10.0 (2×50)"
    text = "\n".join(table1_markdown(runs, "last"))
    row = next(line for line in text.splitlines() if "disturbed:red_cube" in line and TASK in line)
    assert "10.0 ± 10.0 (2×50)" in row and "60.0 (1×50)" in row
    assert "| 2.0 | 98.0 |" in row  # the paper's Table I numbers for Table Cleanup's cube
    average = next(line for line in text.splitlines() if "average, simulation tasks** | disturbed" in line)
    assert "| 10.0 | 60.0 | 2.0 | 98.0 |" in average  # beside the paper's mean over the same row
    assert "over all its rows (DP / MoE-DP): simulation tasks nominal 74.1 / 79.1" in text  # its own, quoted
    assert "average, real-robot tasks" not in text  # no such task here


def test_real_robot_tasks_are_averaged_apart_like_the_papers_table_ii(tmp_path):
    write_run(tmp_path, "dp", 0, {"final": {"nominal": 0.2}})
    write_run(tmp_path, "moe_dp", 0, {"final": {"nominal": 0.4}})
    write_run(tmp_path / "p2c", "dp", 0, {"final": {"nominal": 0.6}}, task="pick_two_cubes")
    write_run(tmp_path / "p2c", "moe_dp", 0, {"final": {"nominal": 1.0}}, task="pick_two_cubes")
    text = "\n".join(table1_markdown(find([tmp_path])[0], "max"))
    sim = next(line for line in text.splitlines() if "average, simulation tasks** | nominal" in line)
    real = next(line for line in text.splitlines() if "average, real-robot tasks** | nominal" in line)
    assert "(1 row) | 20.0 | 40.0 | 100.0 | 100.0 |" in sim  # the paper's Table Cleanup row
    assert "(1 row) | 60.0 | 100.0 | 85.0 | 90.0 |" in real  # and its Pick Two Cubes row


def test_ablation_needs_two_variants_and_lists_the_papers_numbers(tmp_path):
    write_run(tmp_path, "moe_dp", 0, {"final": {"nominal": 1.0}})
    runs, _ = find([tmp_path])
    assert ablation_markdown(runs, "max") == []  # LE alone is not an ablation
    write_run(
        tmp_path / "n",
        "moe_dp",
        0,
        {"final": {"nominal": 0.4}},
        moe={**MOE, "load_balance_weight": 0, "entropy_weight": 0},
    )
    runs, _ = find([tmp_path])
    row = next(line for line in ablation_markdown(runs, "max") if "nominal" in line)
    assert "100.0 (1×50) | – | – | 40.0 (1×50)" in row
    assert "100.0 / 96.7 / 98.3 / 99.3" in row


def test_ablation_average_rows_use_only_rows_every_variant_has(tmp_path):
    variants = {
        "LE": MOE,
        "L": {**MOE, "entropy_weight": 0},
        "E": {**MOE, "load_balance_weight": 0},
        "N": {**MOE, "load_balance_weight": 0, "entropy_weight": 0},
    }
    for i, (name, moe) in enumerate(variants.items()):
        rates = {"nominal": 1.0 - 0.1 * i, "disturbed:red_cube": 0.8 - 0.2 * i}
        if name == "N":
            rates["disturbed:green_cube"] = 0.5  # only N has it: left out of the average
        write_run(tmp_path / name, "moe_dp", 0, {"final": rates}, moe=moe)
    lines = ablation_markdown(find([tmp_path])[0], "last")
    nominal = next(line for line in lines if "**average**" in line and "nominal" in line)
    disturbed = next(line for line in lines if "**average**" in line and "disturbed" in line)
    assert "nominal (1 row) | 100.0 | 90.0 | 80.0 | 70.0 | 100.0 / 96.7 / 98.3 / 99.3 |" in nominal
    assert "disturbed (1 row) | 80.0 | 60.0 | 40.0 | 20.0 | 98.0 / 33.3 / 64.7 / 44.0 |" in disturbed


def write_analysis(run, purity, entropy, utilisation):
    demos = {
        "purity": purity,
        "purity_chance": 0.3,
        "nmi": purity / 2,
        "mean_entropy_normalised": entropy,
        "experts_used": sum(u > 0 for u in utilisation),
        "utilisation": utilisation,
    }
    (run / "analysis").mkdir()
    (run / "analysis" / "analysis.json").write_text(
        json.dumps({"num_experts": len(utilisation), "demos": demos})
    )


def test_ablation_skill_scores_show_uniform_and_collapsed_routers_apart(tmp_path):
    le = write_run(tmp_path / "LE", "moe_dp", 0, {"final": {"nominal": 1.0}})
    e = write_run(
        tmp_path / "E", "moe_dp", 0, {"final": {"nominal": 0.5}}, moe={**MOE, "load_balance_weight": 0}
    )
    write_analysis(le, 0.9, 0.1, [0.25, 0.25, 0.25, 0.25])
    runs, _ = find([tmp_path])
    assert ablation_skills_markdown(runs) == []  # one analysed variant compares with nothing
    write_analysis(e, 0.4, 0.02, [0.9, 0.1, 0.0, 0.0])
    other = write_run(tmp_path / "LE", "moe_dp", 0, {"final": {"nominal": 1.0}}, task="pick_two_cubes")
    write_analysis(other, 0.8, 0.1, [0.5, 0.5])  # a task with LE only is not part of the ablation
    table = ablation_skills_markdown(find([tmp_path])[0])
    assert not any("pick_two_cubes" in line for line in table)
    rows = {line.split(" | ")[2]: line for line in table if TASK in line}
    assert "| 1 | 0.90 (0.30) | 0.45 | 0.10 | 4.0 of 4 | 0.25 |" in rows["LE"]
    assert "| 1 | 0.40 (0.30) | 0.20 | 0.02 | 2.0 of 4 | 0.90 |" in rows["E"]


def test_a_broken_analysis_json_is_named(tmp_path):
    run = write_run(tmp_path, "moe_dp", 0, {"final": {"nominal": 1.0}})
    (run / "analysis").mkdir()
    (run / "analysis" / "analysis.json").write_text(json.dumps({"num_experts": 4, "demos": {"purity": 1.0}}))
    with pytest.raises(ReportError, match="analysis.json: no usable demos scores"):
        find([tmp_path])


def test_control_results_are_read_from_the_run_they_steered(tmp_path):
    run = write_run(tmp_path, "moe_dp", 0, {"final": {"nominal": 1.0}}, task="pick_two_cubes")
    folder = run / "control" / "oracle-red_cube,green_cube"
    folder.mkdir(parents=True)
    episodes = [
        {"commanded_order": ["pick_red", "pick_green"], "completion_order": done}
        for done in (["pick_red", "pick_green"], ["pick_red"], ["pick_green", "pick_red"], [])
    ]
    (folder / "control.json").write_text(
        json.dumps(
            {
                "controller": "oracle",
                "order": ["pick_red", "pick_green"],
                "expert_choice": "masked",
                "context": "demo",
                "summary": {"successes": 7, "episodes": 10},
                "episodes": episodes,
            }
        )
    )
    (folder / "eval.json").write_text(
        json.dumps({"subtask_names": ["pick_green", "pick_red"], "summary": {}})
    )
    seen = run / "control" / "oracle-green-red"
    seen.mkdir(parents=True)
    (seen / "control.json").write_text(
        json.dumps(
            {
                "controller": "oracle",
                "order": ["pick_green", "pick_red"],
                "summary": {"successes": 9, "episodes": 10},
            }
        )
    )
    (seen / "eval.json").write_text(json.dumps({"subtask_names": ["pick_green", "pick_red"], "summary": {}}))
    _, controls = find([tmp_path])
    rows = [x for x in control_markdown(controls) if "oracle" in x]
    assert (
        "| pick_two_cubes | oracle | shares | real | pick_green → pick_red | yes | 9/10 | – | 100 % | – | "
        "`pick_two_cubes/moe_dp/seed0` |"
    ) == rows[0]
    # how far the episodes got in the commanded order: 2, 1, 0 (wrong first subtask) and 0 of 2
    assert (
        "| pick_two_cubes | oracle | masked | demo | pick_red → "
        "pick_green | no | 7/10 | 0.8 of 2 | 100 % | 7/10 / 6/10 |" in rows[1]
    )


def test_controls_folders_add_their_table_iv_rows_but_not_their_runs(tmp_path):
    """A policy trained on other demos (a remedy) is steered and reported, not averaged into Table I."""
    main = write_run(tmp_path / "main", "moe_dp", 0, {"final": {"nominal": 0.9}}, task="pick_two_cubes")
    remedy = write_run(
        tmp_path / "remedies", "moe_dp", 0, {"final": {"nominal": 0.25}}, task="pick_two_cubes"
    )
    for run, successes in ((main, 0), (remedy, 7)):
        folder = run / "control" / "oracle-3-4-1-2-masked"
        folder.mkdir(parents=True)
        (folder / "control.json").write_text(
            json.dumps(
                {
                    "controller": "oracle",
                    "order": ["pick_red", "pick_green"],
                    "summary": {"successes": successes, "episodes": 10},
                }
            )
        )
    runs, controls = find([tmp_path / "main"], [tmp_path / "remedies"])
    assert [r.path for r in runs] == [main]
    assert sorted((c.successes, c.nominal) for c in controls) == [(0, 0.9), (7, 0.25)]
    with pytest.raises(ReportError, match="nowhere: no such file"):
        find([tmp_path / "main"], [tmp_path / "nowhere"])


def test_automoe_rows_compare_table2_with_the_search_choice_and_adaptive_and_count_the_search(
    tmp_path, capsys
):
    write_run(tmp_path / "runs", "moe_dp", 0, {"final": {"nominal": 0.5, "disturbed:red_cube": 0.2}})
    write_run(tmp_path / "runs", "moe_dp", 1, {"final": {"nominal": 0.7, "disturbed:red_cube": 0.4}})
    auto = tmp_path / "automoe"
    chosen = {**MOE, "num_experts": 8, "top_k": 1, "entropy_weight": 0.005}
    write_run(
        auto / "chosen", "moe_dp", 0, {"final": {"nominal": 0.9, "disturbed:red_cube": 0.6}}, moe=chosen
    )
    for seed, success, experts, beta in ((0, 0.8, 12, 0.002), (1, 0.6, 16, 0.0013)):
        adaptive = write_run(auto / "adaptive", "moe_dp", seed, {"final": {"nominal": success}})
        config = json.loads((adaptive / "config.json").read_text())
        (adaptive / "config.json").write_text(
            json.dumps(
                {**config, "adaptive": {"every_steps": 1000, "prune_share": 0.25, "target_entropy": 0.2}}
            )
        )
        summary = json.loads((adaptive / "summary.json").read_text())
        (adaptive / "summary.json").write_text(
            json.dumps({**summary, "adaptive": {"active_experts": experts, "entropy_weight": beta}})
        )
    trials = auto / "search" / "auto_moe" / TASK
    for name, wall in (("a", 120.0), ("b", 240.0)):
        trial = trials / name
        trial.mkdir(parents=True)
        (trial / "config.json").write_text(
            (adaptive / "config.json").read_text().replace('"every_steps": 1000', '"every_steps": 0')
        )
        (trial / "summary.json").write_text(
            json.dumps({"step": 2000, "total_steps": 9500, "wall_seconds": wall})
        )
    (trials / "b" / "eval" / "auto_moe").mkdir(parents=True)
    (trials / "b" / "eval" / "auto_moe" / "eval.json").write_text(
        json.dumps(
            {
                "task": TASK,
                "summary": {"nominal": {"success_rate": 0.5, "episodes": 20}},
                "timing": {"wall_seconds": 300.0},
            }
        )
    )
    (trials / "best.set").write_text(
        "# valid/loss 0.1\npolicy.moe.num_experts=8\npolicy.moe.top_k=4\n"
        "policy.moe.load_balance_weight=0.01712825153837959\n"
        "policy.moe.entropy_weight=0.009602700569429034\n"
    )
    out = tmp_path / "results.md"
    assert moedp(["report", str(tmp_path / "runs"), "--automoe", str(auto), "--out", str(out)]) == 0
    text = out.read_text()
    table = text[text.index("## Automatic MoE configuration") :]
    rows = {line.split(" | ")[0].strip("| "): line for line in table.splitlines() if line.startswith("| ")}
    assert (
        "16 experts, top-2" in rows["paper Table 2"]
        and "60.0 ± 10.0 (2×50) | 30.0 ± 10.0 (2×50)" in rows["paper Table 2"]
    )
    assert "8 experts, top-1, λ 0.1, β 0.005" in rows["`--auto-moe` choice"]
    assert "90.0 (1×50) | 60.0 (1×50)" in rows["`--auto-moe` choice"]
    assert "2 trials: 6 core-min training + 5 core-min closed-loop scoring" in rows["`--auto-moe` choice"]
    # the starting setting once, where each seed's adaptation ended seed by seed
    assert rows["adaptive (in-run)"].count("adapting every 1000 steps") == 1
    assert "→ 12 / 16 experts, β 0.002 / 0.0013 at the end" in rows["adaptive (in-run)"]
    assert "| 70.0 ± 10.0 (2×50) | – |" in rows["adaptive (in-run)"]
    # the searched and adaptive runs are no MoE-DP cells of Table I
    assert "60.0 ± 10.0 (2×50)" in text[text.index("## DP vs MoE-DP") : text.index("## Automatic")]
    assert "90.0" not in text[: text.index("## Automatic")]
    # a search whose choice is not trained yet says what it chose, spelled as a trained run's setting
    searched = "\n".join(automoe_markdown([], read_automoe([auto / "search"])))
    assert (
        "| `--auto-moe` choice | 8 experts, top-4, λ 0.017, β 0.0096 (chosen, not trained yet) |" in searched
    )
    write_run(auto / "chosen", "dp", 0, {"final": {"nominal": 0.1}})
    from helpers import exit_status

    status, err = exit_status(
        ["report", str(tmp_path / "runs"), "--automoe", str(auto), "--out", str(out), "--overwrite"], capsys
    )
    assert status == 2 and "a dp run; --automoe folders hold MoE-DP runs only" in err


def test_notes_split_at_the_marker_line_wherever_it_stands(tmp_path):
    notes = tmp_path / "notes.md"
    for text, expected in [
        ("Lead.\n<!-- more -->  \nRest.\n", ("Lead.", "Rest.")),
        ("<!-- more -->\nAll below.\n", ("", "All below.")),
        ("All above.\n<!-- more -->", ("All above.", "")),
        ("No marker; <!-- more --> inline.\n", ("No marker; <!-- more --> inline.", "")),
    ]:
        notes.write_text(text)
        assert split_notes(notes) == expected


def test_cli_writes_markdown_and_figures_and_rejects_a_path_without_runs(tmp_path, capsys):
    write_run(tmp_path / "runs", "dp", 0, {"final": {"nominal": 0.5}})
    write_run(tmp_path / "runs", "moe_dp", 0, {"final": {"nominal": 0.75}})
    notes = tmp_path / "notes.md"
    notes.write_text("Our honest paragraph.\n\n<!-- more -->\n\nHow it was measured.\n")
    out = tmp_path / "docs" / "results.md"
    assert moedp(["report", str(tmp_path / "runs"), "--out", str(out), "--notes", str(notes)]) == 0
    text = out.read_text()
    # one evaluation per run: no table claims the paper's best-during-training metric
    assert "paper's metric" not in text and "last evaluation of each run" in text
    assert "<!-- more -->" not in text
    # the answer above the tables, the provenance below them
    assert (
        text.index("Our honest paragraph.")
        < text.index("## DP vs MoE-DP")
        < text.index("## Notes")
        < text.index("How it was measured.")
        < text.index("## Runs")
    )
    assert "50.0 (1×50) | 75.0 (1×50)" in text
    assert (tmp_path / "docs" / "results_figures" / "table1.png").stat().st_size > 1000
    assert (tmp_path / "docs" / "results_figures" / "learning_curves.png").is_file()
    assert not (tmp_path / "docs" / "results_figures" / "ablation.png").exists()  # LE alone: no ablation
    write_run(
        tmp_path / "runs" / "n",
        "moe_dp",
        0,
        {"final": {"nominal": 0.25}},
        moe={**MOE, "load_balance_weight": 0, "entropy_weight": 0},
    )
    assert moedp(["report", str(tmp_path / "runs"), "--out", str(out), "--overwrite"]) == 0
    assert "![ablation bars](results_figures/ablation.png)" in out.read_text()
    assert (tmp_path / "docs" / "results_figures" / "ablation.png").stat().st_size > 1000

    empty = tmp_path / "empty"
    empty.mkdir()
    from helpers import exit_status

    status, err = exit_status(["report", str(empty), "--out", str(tmp_path / "x.md")], capsys)
    assert status == 2 and "no run folders under" in err
    assert not (tmp_path / "x.md").exists()
    with pytest.raises(ReportError, match="no such file"):
        find([tmp_path / "missing"])


def test_export_keeps_float16_weights_not_training_checkpoints_and_skips_unfinished_runs(tmp_path):
    import torch
    from safetensors import safe_open

    from moedp.policy import DiffusionPolicy, PolicyConfig

    root, to = tmp_path / "runs", tmp_path / "results"
    done = write_run(root, "dp", 0, {"final": {"nominal": 0.5}})
    policy = DiffusionPolicy(PolicyConfig.from_dict(json.loads((done / "config.json").read_text())["policy"]))
    policy.save_pretrained(done / "checkpoints" / "latest" / "policy")
    (done / "checkpoints" / "latest" / "optimizer.safetensors").write_bytes(b"optimiser state")
    training = write_run(root, "moe_dp", 0, {})
    (training / "summary.json").write_text(
        json.dumps({"step": 4000, "total_steps": 9500, "wall_seconds": 60.0})
    )
    write_run(root, "dp", 1, {})  # trained (write_run's summary says 9500 of 9500), not evaluated yet
    # an --auto-moe trial ASHA stopped early: its small files and the search's choice go, no weights
    trial = root / "search" / "auto_moe" / TASK / "t1"
    trial.parent.mkdir(parents=True)
    write_run(tmp_path / "scratch", "moe_dp", 0, {"auto_moe": {"nominal": 0.3}}).rename(trial)
    (trial / "summary.json").write_text(json.dumps({"step": 2000, "total_steps": 9500, "wall_seconds": 60.0}))
    policy.save_pretrained(trial / "checkpoints" / "latest" / "policy")
    (trial.parent / "best.set").write_text("policy.moe.num_experts=8\n")
    out = subprocess.run(
        [sys.executable, "-m", "moedp", "export", "--root", str(root), "--to", str(to)],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    exported = to / TASK / "dp" / "seed0"
    assert (exported / "eval" / "final" / "eval.json").is_file() and (exported / "metrics.jsonl").is_file()
    kept = exported / "checkpoints" / "latest" / "policy"
    assert sorted(p.name for p in (exported / "checkpoints" / "latest").iterdir()) == ["policy"]
    with safe_open(str(kept / "model.safetensors"), framework="pt") as f:
        assert {f.get_tensor(k).dtype for k in f.keys() if f.get_tensor(k).is_floating_point()} == {
            torch.float16
        }
    again = DiffusionPolicy.from_pretrained(kept)
    for name, tensor in policy.state_dict().items():
        torch.testing.assert_close(again.state_dict()[name], tensor, atol=1e-3, rtol=1e-3)
    assert "1 runs there have kept weights" in out
    exported_trial = to / trial.relative_to(root)
    assert (exported_trial / "eval" / "auto_moe" / "eval.json").is_file() and (
        exported_trial / "summary.json"
    ).is_file()
    assert not (exported_trial / "checkpoints").exists()
    assert (exported_trial.parent / "best.set").read_text() == "policy.moe.num_experts=8\n"
    assert not (to / TASK / "moe_dp").exists() and "still training (4000/9500 steps)" in out
    assert not (to / TASK / "dp" / "seed1").exists() and "final evaluation not written yet" in out


def test_export_keeps_the_weights_of_the_named_seeds_only(tmp_path):
    from moedp.policy import DiffusionPolicy, PolicyConfig

    root, to = tmp_path / "runs", tmp_path / "results"
    for seed in (0, 1):
        run = write_run(root, "dp", seed, {"final": {"nominal": 0.5}})
        config = PolicyConfig.from_dict(json.loads((run / "config.json").read_text())["policy"])
        DiffusionPolicy(config).save_pretrained(run / "checkpoints" / "latest" / "policy")
    argv = ["export", "--root", str(root), "--to", str(to), "--weight-seeds", "0"]
    out = subprocess.run([sys.executable, "-m", "moedp", *argv], capture_output=True, text=True, check=True)
    kept = to / TASK / "dp" / "seed0" / "checkpoints" / "latest" / "policy" / "model.safetensors"
    assert kept.is_file() and "1 runs there have kept weights" in out.stdout
    left = to / TASK / "dp" / "seed1"
    assert (left / "eval" / "final" / "eval.json").is_file() and not (left / "checkpoints").exists()
    none = tmp_path / "no_weights"  # the option with no seed: the small files only
    argv = ["export", "--root", str(root), "--to", str(none), "--weight-seeds"]
    out = subprocess.run([sys.executable, "-m", "moedp", *argv], capture_output=True, text=True, check=True)
    assert "0 runs there have kept weights" in out.stdout and not list(none.rglob("model.safetensors"))


def test_dense_baseline_is_a_column_of_table1_ablation_and_headline_with_parameter_counts(tmp_path):
    for task in (TASK, "hammer_cleanup"):
        write_run(tmp_path, "dp", 0, {"final": {"nominal": 0.2, "disturbed:hammer": 0.1}}, task=task)
        write_run(tmp_path, "moe_dp", 0, {"final": {"nominal": 0.8, "disturbed:hammer": 0.6}}, task=task)
        write_run(
            tmp_path,
            "moe_dp_N",
            0,
            {"final": {"nominal": 0.7, "disturbed:hammer": 0.3}},
            task=task,
            moe={**MOE, "load_balance_weight": 0, "entropy_weight": 0},
        )
    write_run(tmp_path, "dp_mlp", 0, {"final": {"nominal": 0.5, "disturbed:hammer": 0.4}}, task=TASK)
    write_run(tmp_path, "dp_mlp_wide", 0, {"final": {"nominal": 0.6, "disturbed:hammer": 0.2}}, task=TASK)
    for method in ("dp", "moe_dp", "dp_mlp"):  # a real-robot task outside the ablation
        write_run(
            tmp_path, method, 0, {"final": {"nominal": 0.9, "disturbed:red_cube": 0.1}}, task="pick_two_cubes"
        )
    runs, _ = find([tmp_path])
    assert {r.variant for r in runs} == {"dp", "LE", "N", "dp_mlp", "dp_mlp_wide"}
    table = "\n".join(table1_markdown(runs, "last")).splitlines()
    assert "| task | condition | DP | DP-MLP | DP-MLP-wide | MoE-DP | paper DP | paper MoE-DP |" in table
    assert (
        f"| {TASK} | nominal | 20.0 (1×50) | 50.0 (1×50) | 60.0 (1×50) | 80.0 (1×50) | 100.0 | 100.0 |"
        in table
    )
    # hammer_cleanup has no DP-MLP run: its average over the two nominal rows is not given
    average = next(line for line in table if "average, simulation tasks** | nominal" in line)
    assert average.startswith("| **average, simulation tasks** | nominal (2 rows) | 20.0 | – | – | 80.0 |")
    ablation = "\n".join(ablation_markdown(runs, "last"))
    assert "| LE | L | E | N | DP-MLP | DP-MLP-wide |" in ablation
    headline = "\n".join(headline_markdown(runs))
    assert "| rows | DP | DP-MLP | DP-MLP-wide | MoE-DP | MoE-DP N | paper DP | paper MoE-DP |" in headline
    assert (
        "| simulation tasks (Table I), nominal (2 rows) | 20.0 | – | – | 80.0 | 70.0 | 93.3 | 92.0 |"
        in headline
    )
    assert "| real-robot tasks (Table II), nominal (1 row) | 90.0 | 90.0 | – | 90.0 | – |" in headline
    # the ablation's rows stay its two tasks: pick_two_cubes' DP-MLP run does not make it one
    assert (
        "| ablation tasks (hammer_cleanup, table_cleanup), nominal (2 rows) | 20.0 | – | – | 80.0 | 70.0 |"
        in headline
    )
    # the parameter-matched baseline's own rows: every method on the one task it ran
    assert f"| DP-MLP-wide tasks ({TASK}), nominal (1 row) | 20.0 | 50.0 | 60.0 | 80.0 | 70.0 |" in headline
    assert f"| DP-MLP-wide tasks ({TASK}), disturbed (1 row) | 10.0 | 40.0 | 20.0 | 60.0 | 30.0 |" in headline
    params = "\n".join(parameters_markdown(runs)).splitlines()
    row = next(line for line in params if TASK in line)
    dp, dense, wide, moe = (cell.strip() for cell in row.split("|")[3:7])
    total = {
        name: float(text.split("k")[0])
        for name, text in (("dp", dp), ("dense", dense), ("wide", wide), ("moe", moe))
    }
    assert total["dp"] < total["dense"] < total["wide"] <= total["moe"]
    assert total["moe"] - total["wide"] < 0.05 * total["moe"]  # about MoE-DP's total: all but the router
    assert wide.split(" / ")[0] == wide.split(" / ")[1]
    assert moe.split(" / ")[0] != moe.split(" / ")[1]  # MoE-DP runs 2 of its 16 experts per step
    assert dense.split(" / ")[0] == dense.split(" / ")[1]


def test_recovery_counts_the_interrupted_subtask_done_after_the_disturbance(tmp_path):
    """New records carry "recovered"; older ones are judged from their subtask steps by the same rule."""

    def episode(fired_at, placed_at, **extra):
        return {
            "condition": "disturbed:red_cube",
            "disturbance_fired": fired_at is not None,
            "disturbance_step": fired_at,
            "subtask_done_steps": {"pick_red_cube": 40, "place_red_cube": placed_at},
            **extra,
        }

    old = write_run(tmp_path, "dp", 0, {"final": {"disturbed:red_cube": 0.0}})
    new = write_run(tmp_path, "moe_dp", 0, {"final": {"disturbed:red_cube": 0.0}})
    for run, episodes in (
        (old, [episode(50, 120), episode(50, None), episode(None, 90)]),
        (new, [episode(50, None, recovered=True), episode(60, 30, recovered=False)]),
    ):
        path = run / "eval" / "final" / "eval.json"
        path.write_text(json.dumps({**json.loads(path.read_text()), "episodes": episodes}))
    runs, _ = find([tmp_path])
    by_method = {r.method: r for r in runs}
    assert by_method["dp"].recovered("disturbed:red_cube") == (1, 2)  # placed after it fired; never placed
    assert by_method["moe_dp"].recovered("disturbed:red_cube") == (1, 2)  # the records' own flags
    table = "\n".join(recovery_markdown(runs))
    assert "| cpu_lowdim | table_cleanup | disturbed:red_cube | 1/2 (50%) | 1/2 (50%) |" in table


def test_compare_pairs_runs_seed_for_seed_and_lists_the_unpaired(tmp_path, capsys):
    from moedp.report.paired import final_loss, paired_markdown

    a, b = tmp_path / "fp32", tmp_path / "bf16"
    for seed, (x, y) in enumerate([(0.9, 0.8), (0.7, 0.6)]):
        write_run(a, "moe_dp", seed, {"final": {"nominal": x, "disturbed:cube": x / 2}})
        write_run(b, "moe_dp", seed, {"final": {"nominal": y, "disturbed:cube": y / 2}})
    write_run(a, "dp", 0, {"final": {"nominal": 0.5}})  # no partner
    write_run(b, "moe_dp", 2, {})  # not evaluated yet
    # the ablation's entropy-only run of seed 0: an MoE-DP too, but not the paper's LE
    write_run(a, "moe_dp_E", 0, {"final": {"nominal": 0.1}}, moe={**MOE, "load_balance_weight": 0})
    runs_a, _ = find([a])
    runs_b, _ = find([b])
    lines = paired_markdown(runs_a, runs_b, ("fp32", "bf16"))
    table = [line.strip("| ").split(" | ") for line in lines if line.startswith("| ")]
    assert table[0][4:6] == ["nominal fp32", "nominal bf16"]
    assert [row[4:6] for row in table[2:]] == [["90", "80"], ["70", "60"], ["**80**", "**70**"]]
    assert table[2][6:8] == ["45", "40"]
    assert final_loss(runs_a[0]) == pytest.approx((1 / 50 + 1 / 100 + 1 / 150) / 3)
    assert "dp, seed 0" in lines[-1] and "seed 2, no evaluation" in lines[-1]
    assert "(table_cleanup, moe_dp E, seed 0)" in lines[-1]
    assert (
        moedp(["compare", str(a), str(b), "--labels", "fp32", "bf16", "--out", str(tmp_path / "c.md")]) == 0
    )
    assert (tmp_path / "c.md").read_text() == "\n".join(lines) + "\n"


def test_an_exported_run_finds_its_skill_map_in_its_analysis_folder(tmp_path):
    from moedp.run_folder import RunFolder

    run = write_run(tmp_path, "moe_dp", 0, {"final": {"nominal": 0.5}})
    folder = RunFolder(run)
    assert folder.skill_map_path == run / "skill_map.json"  # none yet: where analyze writes it
    (run / "analysis").mkdir()
    (run / "analysis" / "skill_map.json").write_text("{}")  # what `moedp export` keeps
    assert folder.skill_map_path == run / "analysis" / "skill_map.json"
    (run / "skill_map.json").write_text("{}")
    assert folder.skill_map_path == run / "skill_map.json"
