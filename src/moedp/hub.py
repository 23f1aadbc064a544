"""Runs, policies and datasets by Hugging Face Hub repo id, through the real huggingface_hub.

| given | becomes |
| --- | --- |
| a local path: it exists, cannot be a repo id (`/abs`, `./x`, `name`) or its first folder exists | itself |
| `org/name[@revision]` (`--run`, `--checkpoint`, `from_pretrained`) | the model repo's snapshot folder |
| `org/name[@revision][/file.hdf5]` (`--dataset`) | the dataset repo's LeRobot folder, one hdf5, or the file |

A repo id is looked up with `huggingface_hub.snapshot_download`: downloaded into the cache
(`HF_HOME`, `HF_HUB_CACHE`) when online, found there only when `HF_HUB_OFFLINE=1`. A run from the
Hub is read in the cache and never written there: what commands write for it (eval/, analysis/,
control/, skill_map.json) goes to `runs/hub/<org>/<name>/` under the working directory
(`outputs_for`). `push_run` / `push_policy` build the repo's folder (`build_run_repo` /
`build_policy_repo`: what would be uploaded, model card included) and upload it with
`HfApi.upload_folder`. The layout of a pushed run: docs/training.md#runs-and-policies-on-the-hugging-face-hub.

huggingface_hub is imported inside the functions, so importing this module (run_folder does)
costs nothing and the robot-side install does not need it.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

from moedp.errors import MoedpError

HUB_RUNS_DIR = Path("runs") / "hub"  # a Hub run's outputs: HUB_RUNS_DIR/<org>/<name> under the working dir
CARD_FILE = "README.md"
HDF5_SUFFIXES = (".hdf5", ".h5")
LIBRARY_NAME = "moedp"


class HubError(MoedpError, ValueError):
    """A repo id that cannot be resolved or pushed; the message names it and what was expected."""


# --- repo ids ------------------------------------------------------------------------------------
def parse_repo_spec(
    value: str | os.PathLike, path_in_repo: bool = False
) -> tuple[str, str | None, str | None] | None:
    """(repo_id, revision, path in repo) when `value` reads as `org/name[@revision]` (with
    `path_in_repo`: `org/name[@revision]/sub/file`), else None. Never looks at the disk."""
    text = str(value)
    if text.startswith(("/", "./", "../", "~", "\\")) or "\\" in text:
        return None
    parts = text.split("/")
    if len(parts) < 2 or (len(parts) > 2 and not path_in_repo) or "" in parts:
        return None
    name, _, revision = parts[1].partition("@")
    repo_id = f"{parts[0]}/{name}"
    try:  # the Hub's own rule for names
        from huggingface_hub.errors import HFValidationError
        from huggingface_hub.utils import validate_repo_id
    except ImportError:  # the robot-side install: no Hub, every path is local
        return None
    try:
        validate_repo_id(repo_id)
    except HFValidationError:
        return None
    return repo_id, revision or None, "/".join(parts[2:]) or None


def is_local(value: str | os.PathLike) -> bool:
    """True for a path used as a local one: it exists, it cannot be a repo id, or (no @revision) its
    first folder exists here, so that a typo in `runs/name` gets the local error, not a Hub lookup."""
    spec = parse_repo_spec(value, path_in_repo=True)
    if Path(value).expanduser().exists() or spec is None:
        return True
    return spec[1] is None and Path(str(value).split("/")[0]).is_dir()


def cache_location(path: str | os.PathLike) -> tuple[str, str, str, str] | None:
    """(repo_type, repo_id, commit, path in repo) of a path inside a Hugging Face cache snapshot
    (`.../models--org--name/snapshots/<commit>/...`), else None. No I/O."""
    parts = Path(path).absolute().parts
    for i in range(len(parts) - 2, 0, -1):
        if parts[i] == "snapshots" and "--" in parts[i - 1]:
            kind, *names = parts[i - 1].split("--")  # huggingface_hub's REPO_ID_SEPARATOR
            if kind in ("models", "datasets", "spaces") and len(names) == 2 and all(names):
                return kind[:-1], "/".join(names), parts[i + 1], "/".join(parts[i + 2 :])
    return None


def outputs_for(path: str | os.PathLike) -> Path | None:
    """Where commands write for a run read from the Hugging Face cache: runs/hub/<org>/<name>
    (relative to the working directory); None for any other path."""
    location = cache_location(path)
    if location is None or location[3]:
        return None
    return HUB_RUNS_DIR.joinpath(*location[1].split("/"))


def _offline() -> bool:
    from huggingface_hub import constants

    return bool(constants.HF_HUB_OFFLINE)


def _cache_dir() -> str:
    from huggingface_hub import constants

    return constants.HF_HUB_CACHE


def snapshot(
    repo_id: str,
    revision: str | None = None,
    repo_type: str = "model",
    what: str = "--run",
    allow_patterns: list[str] | None = None,
) -> Path:
    """The repo's snapshot folder in the Hugging Face cache (downloaded unless HF_HUB_OFFLINE=1).
    Every failure is one HubError line naming `what`, the repo id and the reason."""
    from huggingface_hub import snapshot_download
    from huggingface_hub.errors import (
        GatedRepoError,
        HfHubHTTPError,
        IncompleteSnapshotError,
        LocalEntryNotFoundError,
        RepositoryNotFoundError,
        RevisionNotFoundError,
    )

    spec = repo_id + (f"@{revision}" if revision else "")
    named = f"{what} {spec}: no such local path, and the Hugging Face {repo_type} repo {spec}"
    try:
        return Path(
            snapshot_download(
                repo_id,
                repo_type=repo_type,
                revision=revision,
                allow_patterns=allow_patterns,
                library_name=LIBRARY_NAME,
            )
        )
    except RevisionNotFoundError:
        raise HubError(f"{named} has no revision {revision!r}") from None
    except (RepositoryNotFoundError, GatedRepoError):
        raise HubError(f"{named} does not exist or is private/gated (log in with `hf auth login`)") from None
    except IncompleteSnapshotError:
        offline = " and HF_HUB_OFFLINE=1 is set" if _offline() else ""
        raise HubError(
            f"{named} is only partly in the cache {_cache_dir()}{offline}; download it again online"
        ) from None
    except LocalEntryNotFoundError:
        reason = "HF_HUB_OFFLINE=1 is set" if _offline() else "the Hub could not be reached"
        raise HubError(f"{named} is not in the cache {_cache_dir()} and {reason}") from None
    except HfHubHTTPError as err:
        raise HubError(f"{named}: {str(err).splitlines()[0]}") from None


def resolve_run(run: str | os.PathLike, what: str = "--run") -> Path:
    """A local run or policy folder as given; a model repo id -> its snapshot folder."""
    if is_local(run):
        return Path(run)
    spec = parse_repo_spec(run)
    if spec is None:  # org/name/more: a local path that does not exist
        return Path(run)
    return snapshot(spec[0], spec[1], "model", what)


def resolve_pretrained(name_or_path: str | os.PathLike) -> Path:
    """DiffusionPolicy.from_pretrained's folder: a local path as given; a repo id -> the policy
    folder of its snapshot (the repo root for a pushed policy; the checkpoint rule of
    moedp.run_folder for a pushed run). Raises CheckpointError."""
    from moedp.policy.checkpoint import CheckpointError

    if is_local(name_or_path):
        return Path(name_or_path)
    try:
        folder = resolve_run(name_or_path, what="from_pretrained")
    except HubError as err:
        raise CheckpointError(str(err)) from None
    from moedp.run_folder import RunFolderError, resolve_policy_path

    try:
        return resolve_policy_path(folder)[1]
    except RunFolderError:
        raise CheckpointError(
            f"from_pretrained {name_or_path}: the repo holds neither a policy folder "
            "(config.json + model.safetensors) nor a run pushed by moedp"
        ) from None


def resolve_dataset(dataset: str | os.PathLike) -> Path:
    """`moedp train --dataset`: a local path, absolute, as before; `org/name[@revision]` -> the
    dataset repo's snapshot (a LeRobot v3 folder as it is, else the repo's one hdf5);
    `org/name[@revision]/path/file.hdf5` -> that file (only it is downloaded)."""
    if is_local(dataset):
        return Path(dataset).expanduser().absolute()
    repo_id, revision, inside = parse_repo_spec(dataset, path_in_repo=True)
    folder = snapshot(repo_id, revision, "dataset", "--dataset", allow_patterns=[inside] if inside else None)
    if inside:
        if not (folder / inside).is_file():
            raise HubError(f"--dataset {dataset}: the dataset repo {repo_id} has no file {inside}")
        return folder / inside
    if (folder / "meta" / "info.json").is_file():  # a LeRobot dataset: the trainer converts it
        return folder
    files = sorted(str(p.relative_to(folder)) for p in folder.rglob("*") if p.suffix in HDF5_SUFFIXES)
    if len(files) != 1:
        listed = f" ({', '.join(files[:5])})" if files else ""
        raise HubError(
            f"--dataset {dataset}: the dataset repo {repo_id} is not a LeRobot v3 dataset (no "
            f"meta/info.json) and holds {len(files)} hdf5 files{listed}; name one: "
            f"--dataset {repo_id}{'@' + revision if revision else ''}/FILE.hdf5"
        )
    return folder / files[0]


# --- what a push uploads --------------------------------------------------------------------------
def describe_dataset(dataset: str | None) -> tuple[str, str | None]:
    """(markdown text, Hub dataset repo id or None) naming a run's training data without its
    local path: a Hub dataset by repo id and commit, a local file by its name (and, for a
    converted LeRobot dataset, the dataset it came from)."""
    if not dataset:
        return "unknown", None
    location = cache_location(dataset)
    if location is None:
        source = _lerobot_source(dataset)
        if source is not None:
            text, repo = describe_dataset(source)
            return f"`{Path(dataset).name}`, converted from the LeRobot dataset {text}", repo
        return f"`{Path(dataset).name}`", None
    kind, repo_id, commit, inside = location
    prefix = "datasets/" if kind == "dataset" else ""
    where = f"commit {commit[:7]}" + (f", {inside}" if inside else "")
    text = f"[{repo_id}](https://huggingface.co/{prefix}{repo_id}) ({where})"
    return text, repo_id if kind == "dataset" else None


def _lerobot_source(dataset: str) -> str | None:
    """The LeRobot folder an imported hdf5 was converted from (its env_args' source), if readable."""
    try:
        from moedp.data.hdf5 import DemoFile

        with DemoFile(dataset) as f:
            source = (f.env_args or {}).get("source") or {}
    except Exception:  # no h5py, no file, not ours: the card just names the file
        return None
    return source.get("path") if source.get("format") == "lerobot" else None


def _method_name(run_config: dict | None, policy_config: dict) -> str:
    from moedp.policy.variants import label_of, label_of_policy

    method = (run_config or {}).get("method")
    return label_of(method) if method else label_of_policy(policy_config)


def _eval_rows(eval_root: Path) -> list[tuple[str, str, dict]]:
    """(evaluation folder, condition, summary) of every `moedp eval` / final evaluation of a run
    (not the ones during training), in folder order."""
    rows = []
    for path in sorted(eval_root.glob("*/eval.json")):
        if path.parent.name.startswith("epoch_"):
            continue
        try:
            summary = json.loads(path.read_text()).get("summary") or {}
        except (OSError, json.JSONDecodeError):
            continue
        rows += [(path.parent.name, condition, s) for condition, s in summary.items()]
    return rows


def model_card(
    policy_config: dict,
    repo_id: str | None = None,
    run_dir: str | os.PathLike | None = None,
    checkpoint: str | None = None,
) -> str:
    """README.md of a pushed policy or run: metadata for the Hub (library, tags, dataset), what was
    trained on what, the run's evaluations, how to load it, and the configuration."""
    from huggingface_hub import ModelCard, ModelCardData  # the Hub's own card and metadata format

    from moedp.run_folder import RunFolder

    run = RunFolder(run_dir) if run_dir is not None else None
    run_config = run.read_config() if run is not None else None
    has_summary = run is not None and run.summary_path.is_file()
    summary = json.loads(run.summary_path.read_text()) if has_summary else {}
    method = _method_name(run_config, policy_config)
    task = (run_config or {}).get("task")
    data_text, data_repo = describe_dataset(((run_config or {}).get("data") or {}).get("dataset"))
    moe = policy_config.get("moe")
    encoder = policy_config.get("encoder") or {}
    tags = [
        "robotics",
        "diffusion-policy",
        LIBRARY_NAME,
        *(["mixture-of-experts"] if moe else []),
        *([task] if task else []),
    ]
    data = ModelCardData(
        library_name=LIBRARY_NAME,
        pipeline_tag="robotics",
        tags=tags,
        datasets=[data_repo] if data_repo else None,
    )
    name = repo_id or "ORG/NAME"
    rows = [
        ("method", method + (f" ({moe['num_experts']} experts, top-{moe['top_k']})" if moe else "")),
        ("task", f"`{task}`" if task else "not recorded (a policy folder)"),
    ]
    if run_config is not None:
        rows += [
            ("training data", data_text),
            (
                "trained",
                f"{summary.get('step', '?')} optimiser steps"
                + (f", preset `{run_config['preset']}`" if run_config.get("preset") else ""),
            ),
            ("checkpoint", f"{checkpoint} (EMA weights)" if checkpoint else "EMA weights"),
        ]
    lowdim = ", ".join(f"{k} ({v})" for k, v in (encoder.get("lowdim") or {}).items()) or "none"
    rows += [
        (
            "observations",
            f"{policy_config.get('n_obs_steps')} steps of: {lowdim}; cameras: "
            f"{', '.join(encoder.get('cameras') or []) or 'none'}",
        ),
        (
            "actions",
            f"{policy_config.get('n_action_steps')} executed of {policy_config.get('horizon')} "
            f"predicted, {policy_config.get('action_dim')}-D",
        ),
    ]
    lines = [
        f"# {method}{' for ' + task if task else ''}",
        "",
        f"A {'Mixture-of-Experts ' if moe else ''}Diffusion Policy trained with moedp"
        f"{' on the robosuite task `' + task + '`' if task else ''}.",
        "",
        "| | |",
        "| --- | --- |",
        *(f"| {k} | {v} |" for k, v in rows),
        "",
    ]
    evals = _eval_rows(run.eval_root) if run is not None else []
    if evals:
        lines += [
            "## Evaluation",
            "",
            "In simulation (`moedp eval`; disturbed: an object is put back where it started once grasped).",
            "",
            "| evaluation | condition | episodes | success | mean steps |",
            "| --- | --- | ---: | ---: | ---: |",
        ]
        lines += [
            f"| {folder} | {condition} | {s.get('episodes', '?')} | {s.get('success_rate', 0):.0%} | "
            f"{s.get('mean_steps', float('nan')):.1f} |"
            for folder, condition, s in evals
        ]
        lines.append("")
    lines += [
        "## Use",
        "",
        "```python",
        "from moedp.policy import DiffusionPolicy",
        "",
        f'policy = DiffusionPolicy.from_pretrained("{name}")  # downloaded into the Hugging Face cache',
        "out = policy.predict_action(obs)  # obs[key]: (B, n_obs_steps, ...) -> out.action",
        "```",
        "",
    ]
    if run_config is not None:
        lines += [
            "```bash",
            f"moedp eval --run {name} --episodes 50   # writes runs/hub/{name}/eval/...",
            f"moedp serve --run {name}",
            "```",
            "",
        ]
    config_text = json.dumps(run_config if run_config is not None else policy_config, indent=2)
    whose = "the run" if run_config is not None else "the policy"
    lines += [
        "## Configuration",
        "",
        f"<details><summary>{whose}'s config.json</summary>",
        "",
        "```json",
        config_text,
        "```",
        "",
        "</details>",
        "",
    ]
    return str(ModelCard(f"---\n{data.to_yaml()}\n---\n\n" + "\n".join(lines)))


def build_policy_repo(
    policy: Any, folder: str | os.PathLike, repo_id: str | None = None, half: bool = False
) -> Path:
    """What `push_policy` uploads, written to `folder`: save_pretrained's files + README.md."""
    folder = Path(folder)
    policy.save_pretrained(folder, half=half)
    (folder / CARD_FILE).write_text(model_card(policy.config.to_dict(), repo_id))
    return folder


def build_run_repo(
    run: str | os.PathLike,
    folder: str | os.PathLike,
    repo_id: str | None = None,
    checkpoint: str | None = None,
) -> Path:
    """What `push_run` uploads, written to `folder`: the run's config.json, summary.json and
    skill_map.json, one checkpoint's policy folder (by the checkpoint rule) as
    checkpoints/<best|latest>/policy/, every eval/*/eval.json but those made while training, and
    README.md. Nothing of training's state (optimiser, metrics, TensorBoard) goes."""
    from moedp.run_folder import (
        CHECKPOINT_NAMES,
        LATEST,
        POLICY_DIR,
        POLICY_FILES,
        SKILL_MAP_FILE,
        RunFolder,
        RunFolderError,
    )

    run_folder, repo = RunFolder(run), RunFolder(folder)
    try:
        run_folder.read_config()
        name, policy_dir = run_folder.resolve_checkpoint(checkpoint)
    except RunFolderError as err:
        raise HubError(str(err)) from None
    name = name if name in CHECKPOINT_NAMES else LATEST  # a policy given by path: where the rule finds it
    for source, target in (
        (run_folder.config_path, repo.config_path),
        (run_folder.summary_path, repo.summary_path),
        (run_folder.skill_map_path, repo.path / SKILL_MAP_FILE),
    ):
        if source.is_file():
            _copy(source, target)
    for file in POLICY_FILES:
        _copy(policy_dir / file, repo.checkpoint(name) / POLICY_DIR / file)
    for path in sorted(run_folder.eval_root.glob("*/eval.json")):
        if not path.parent.name.startswith("epoch_"):
            _copy(path, repo.eval_root / path.parent.name / path.name)
    policy_config = json.loads((policy_dir / "config.json").read_text())
    (repo.path / CARD_FILE).write_text(model_card(policy_config, repo_id, run_folder.path, name))
    return repo.path


def _copy(source: Path, target: Path) -> None:
    target.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(source, target)  # through the cache's symlinks: the repo gets the bytes


# --- uploading -----------------------------------------------------------------------------------
def _upload(
    build, repo_id: str, private: bool | None, token: str | None, revision: str | None, commit_message: str
) -> str:
    """Check the repo id and the network, build the folder in a temporary directory, create the
    model repo if needed and upload the folder in one commit; returns the commit's URL."""
    if parse_repo_spec(repo_id) is None or "@" in repo_id:
        raise HubError(f"push_to_hub {repo_id}: expected a Hugging Face repo id ORG/NAME")
    if _offline():
        raise HubError(f"push_to_hub {repo_id}: HF_HUB_OFFLINE=1 is set; uploading needs the network")
    from huggingface_hub import HfApi
    from huggingface_hub.errors import HfHubHTTPError

    with tempfile.TemporaryDirectory(prefix="moedp-push-") as tmp:
        folder = build(Path(tmp) / "repo")
        api = HfApi(token=token, library_name=LIBRARY_NAME)
        try:
            api.create_repo(repo_id, private=private, exist_ok=True)
            info = api.upload_folder(
                repo_id=repo_id, folder_path=folder, revision=revision, commit_message=commit_message
            )
        except HfHubHTTPError as err:
            raise HubError(f"push_to_hub {repo_id}: {str(err).splitlines()[0]}") from None
    return str(info.commit_url)


def push_policy(
    policy: Any,
    repo_id: str,
    private: bool | None = None,
    token: str | None = None,
    revision: str | None = None,
    commit_message: str = "moedp: upload policy",
    half: bool = False,
) -> str:
    """DiffusionPolicy.push_to_hub: the policy folder and its model card to the model repo `repo_id`."""
    return _upload(
        lambda folder: build_policy_repo(policy, folder, repo_id, half),
        repo_id,
        private,
        token,
        revision,
        commit_message,
    )


def push_run(
    run: str | os.PathLike,
    repo_id: str,
    checkpoint: str | None = None,
    private: bool | None = None,
    token: str | None = None,
    revision: str | None = None,
    commit_message: str = "moedp: upload run",
) -> str:
    """A run folder (build_run_repo's layout) to the model repo `repo_id`; `--run repo_id` then
    reads it in every command. The run is read (and refused with one line) before anything is sent."""
    return _upload(
        lambda folder: build_run_repo(run, folder, repo_id, checkpoint),
        repo_id,
        private,
        token,
        revision,
        commit_message,
    )
