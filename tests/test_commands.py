"""The command layer: arguments are parsed only in moedp.commands, one flag vocabulary (old
spellings warn once), one condition grammar, and one checkpoint rule for a run folder."""

from __future__ import annotations

import re
import tokenize
from pathlib import Path

import pytest

from moedp.cli import build_parser
from moedp.evaluation.conditions import ConditionError, check_conditions, expand_conditions
from moedp.run_folder import RunFolder, RunFolderError, resolve_checkpoint

SRC = Path(__file__).resolve().parents[1] / "src" / "moedp"


def test_no_library_module_parses_arguments():
    parsing = [
        str(p.relative_to(SRC))
        for p in SRC.rglob("*.py")
        if p.parent.name != "commands" and p.name != "cli.py" and re.search(r"\bargparse\b", p.read_text())
    ]
    assert parsing == []


def test_an_old_flag_spelling_still_works_and_warns_once(capsys):
    parser = build_parser(["train"])
    args = parser.parse_args(["train", "--task", "table_cleanup", "--max-steps", "7", "--max-steps", "9"])
    assert args.max_train_steps == 9
    err = capsys.readouterr().err
    assert err.count("--max-steps is deprecated; use --max-train-steps") == 1
    assert (
        "--max-steps"
        not in build_parser(["train"])._subparsers._group_actions[0].choices["train"].format_help()
    )


def test_the_condition_grammar():
    objects = ["red_cube", "green_cube"]
    assert check_conditions("nominal, disturbed:red_cube") == "nominal,disturbed:red_cube"
    assert expand_conditions("both", objects) == ["nominal", "disturbed:red_cube", "disturbed:green_cube"]
    assert expand_conditions("disturbed:green_cube,nominal,both", objects) == [
        "disturbed:green_cube",
        "nominal",
        "disturbed:red_cube",
    ]
    for bad in ("all", "disturbed:", "nominal,,both"):
        with pytest.raises(ConditionError, match="expected nominal, disturbed"):
            check_conditions(bad)
    with pytest.raises(ConditionError, match="unknown condition 'disturbed:hammer'"):
        expand_conditions("disturbed:hammer", objects, "table_cleanup")
    with pytest.raises(ConditionError, match="no disturbance objects"):
        expand_conditions("disturbed", [], "lift")


def test_a_bad_condition_is_an_argument_error_of_every_command_that_takes_one(capsys):
    for command in ("analyze --run r --video-condition",):
        with pytest.raises(SystemExit):
            build_parser([command.split()[0]]).parse_args([*command.split(), "disturbed:"])
        assert "expected nominal, disturbed" in capsys.readouterr().err


def policy_folder(path: Path) -> Path:
    path.mkdir(parents=True)
    (path / "config.json").write_text("{}")
    (path / "model.safetensors").write_bytes(b"")
    return path


def test_the_checkpoint_rule(tmp_path, capsys):
    run = tmp_path / "run"
    (run / "config.json").parent.mkdir()
    (run / "config.json").write_text('{"task": "table_cleanup"}')
    with pytest.raises(
        RunFolderError, match="no checkpoints/best or latest/policy; checkpoints in this run: none"
    ):
        resolve_checkpoint(run)
    latest = policy_folder(run / "checkpoints" / "latest" / "policy")
    assert resolve_checkpoint(run) == ("latest", latest)
    assert capsys.readouterr().out.count("no best checkpoint") == 1  # said once, on the fallback
    with pytest.raises(RunFolderError, match="no checkpoints/best/policy; checkpoints in this run: latest"):
        resolve_checkpoint(run, "best")
    best = policy_folder(run / "checkpoints" / "best" / "policy")
    assert resolve_checkpoint(run) == ("best", best) and capsys.readouterr().out == ""
    assert resolve_checkpoint(run, "latest") == ("latest", latest)
    # a path: a policy folder, a training checkpoint, or another run folder
    assert resolve_checkpoint(run, latest)[1] == latest
    assert resolve_checkpoint(run, run / "checkpoints" / "latest")[1] == latest
    assert resolve_checkpoint(tmp_path, run) == ("best", best)
    with pytest.raises(RunFolderError, match="expected best, latest, a policy folder"):
        resolve_checkpoint(run, tmp_path / "nowhere")
    assert (
        RunFolder(run).eval_dir("best", "nominal,disturbed:red_cube")
        == run / "eval" / "best-nominal+disturbed_red_cube"
    )


def test_the_checkpoint_names_and_the_run_layout_are_spelled_once():
    """Every string constant naming a checkpoint or a file of the run folder is in moedp.run_folder."""
    names = {
        '"best"',
        '"latest"',
        '"checkpoints"',
        '"skill_map.json"',
        '"summary.json"',
        '"metrics.jsonl"',
        '"vlm_knowledge.json"',
    }
    spelled = {}
    for path in SRC.rglob("*.py"):
        with path.open("rb") as f:
            for token in tokenize.tokenize(f.readline):
                if token.type == tokenize.STRING and token.string in names:
                    spelled.setdefault(token.string, set()).add(str(path.relative_to(SRC)))
    assert set(spelled) == names and all(
        places == {"run_folder/__init__.py"} for places in spelled.values()
    ), spelled
