"""Typed `--set`: each value parsed against its config field's type, bad values one line naming key,
expected type and value."""

import subprocess
import sys

import pytest

from moedp.training.config import TrainConfig, apply_overrides
from moedp.training.presets import make_preset


def overridden(*assignments, method="moe_dp") -> TrainConfig:
    config = make_preset("cpu_lowdim", None, method)
    return TrainConfig.from_dict(apply_overrides(config.to_dict(), list(assignments)))


def test_values_take_their_field_types():
    config = overridden(
        'data.key_map={"object": "object_state"}',
        "optim.lr=1",
        "log.wandb=false",
        "policy.unet.down_dims=[8,16]",
        "optim.betas=[0.9,0.99]",
        "optim.max_steps=null",
        "eval.conditions=nominal",
        "data.dataset=/data/x.hdf5",
        'policy.encoder.cameras=["top_image"]',
        "data.key_map.robot0_eef_pos=eef_pos",
        "data.filter_key=valid",
    )
    assert config.data.key_map == {"object": "object_state", "robot0_eef_pos": "eef_pos"}
    assert config.optim.lr == 1.0 and isinstance(config.optim.lr, float)
    assert config.log.wandb is False and config.optim.max_steps is None
    assert config.policy.unet.down_dims == (8, 16) and config.optim.betas == (0.9, 0.99)
    assert config.policy.encoder.cameras == ("top_image",) and config.data.filter_key == "valid"
    assert overridden("data.filter_key=null").data.filter_key is None


@pytest.mark.parametrize(
    "assignment, message",
    [
        (
            'data.key_map={"object": object-state}',
            r"--set data.key_map: expected a JSON object \{name: text\}, "
            r"got '\{\"object\": object-state\}'",
        ),
        ("log.wandb=yes", r"--set log.wandb: expected true or false, got 'yes'"),
        ("optim.lr=1e-3x", r"--set optim.lr: expected a number, got '1e-3x'"),
        ("optim.batch_size=1.5", r"--set optim.batch_size: expected an integer, got '1.5'"),
        ("optim.max_steps=true", r"--set optim.max_steps: expected an integer or null, got 'true'"),
        ("optim.betas=[1]", r"--set optim.betas: expected a JSON list \[a number, a number\], got '\[1\]'"),
        (
            'policy.encoder.lowdim={"state": "x"}',
            r"--set policy.encoder.lowdim: expected a JSON object \{name: an integer\}",
        ),
        (
            "policy.encoder.cameras=top",
            r"--set policy.encoder.cameras: expected a JSON list \[text, ...\], got 'top'",
        ),
        ("optim.lr.x=1", r"--set optim.lr.x: optim.lr is not a config section"),
    ],
)
def test_bad_values_name_key_type_and_value(assignment, message):
    with pytest.raises(ValueError, match=message):
        overridden(assignment)


def test_cli_bad_set_is_one_line_before_any_work(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "moedp",
            "train",
            "--dataset",
            str(tmp_path / "missing.hdf5"),
            "--out",
            str(out),
            "--set",
            "log.wandb=yes",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode != 0
    assert proc.stderr.strip() == "moedp train: error: --set log.wandb: expected true or false, got 'yes'"
    assert not out.exists()


def test_every_package_data_pattern_matches_a_file():
    import tomllib
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    patterns = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"][
        "moedp"
    ]
    assert [p for p in patterns if not list((root / "src" / "moedp").glob(p))] == []


def test_resume_with_a_bad_config_is_one_line(tmp_path):
    from moedp.cli import main

    (tmp_path / "config.json").write_text('{"optim": {"learning_rate": 1}}')
    with pytest.raises(
        SystemExit, match=r"--resume: .*config\.json: unknown config key\(s\) optim.learning_rate"
    ):
        main(["train", "--resume", str(tmp_path)])
    (tmp_path / "config.json").write_text('{"optim": ')
    with pytest.raises(SystemExit, match=r"--resume: .*config\.json: Expecting value"):
        main(["train", "--resume", str(tmp_path)])


def test_a_run_folder_gives_its_typed_config_and_the_demos_it_trained_on(tmp_path):
    from moedp.run_folder import RunFolder, RunFolderError

    from helpers import write_synthetic

    dataset = write_synthetic(tmp_path / "demos.hdf5", lengths=(30, 25, 40, 20))
    config = apply_overrides(
        TrainConfig(task="t").to_dict(),
        [f"data.dataset={dataset}", "data.valid_fraction=0.25", "data.num_demos=3", "seed=5"],
    )
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text(TrainConfig.from_dict(config).to_json())
    typed = RunFolder(run).config()
    assert isinstance(typed, TrainConfig) and typed.seed == 5 and typed.data.num_demos == 3
    data = RunFolder(run).training_data()
    assert (data.train, data.valid) == typed.split_demos(dataset)  # the trainer's own split
    assert len(data.train) == 2 and len(data.valid) == 1 and data.demos == sorted([*data.train, *data.valid])
    (run / "config.json").write_text('{"optim": {"lr": "fast"}}')
    with pytest.raises(RunFolderError, match=r"run/config.json: config optim.lr: expected a number"):
        RunFolder(run).config()


def test_a_policy_config_states_the_observations_it_expects():
    from moedp.policy.config import EncoderConfig, PolicyConfig

    config = PolicyConfig(
        encoder=EncoderConfig(
            cameras=("agentview_image",), image_size=(64, 64), lowdim={"robot0_eef_pos": 3, "object": 14}
        )
    )
    spec = config.observation_spec()
    assert list(spec) == ["robot0_eef_pos", "object", "agentview_image"]  # the encoder's order, cameras last
    assert [(f.shape, f.dtype, f.is_image) for f in spec.values()] == [
        ((3,), "float32", False),
        ((14,), "float32", False),
        ((64, 64, 3), "uint8", True),
    ]
