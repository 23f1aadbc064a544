"""Policies, runs and datasets by Hugging Face Hub repo id (moedp.hub), with the real huggingface_hub
on an offline cache laid out as the library lays out a download. Nothing goes over a network:
HF_HUB_OFFLINE=1 for the subprocesses (the user's path), the same setting for this process."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from huggingface_hub import constants, get_cached_repo_tree, scan_cache_dir, snapshot_download
from huggingface_hub._tree_cache import TreeCacheEntry, write_tree_cache
from huggingface_hub.file_download import (
    _cache_commit_hash_for_specific_revision,
    _create_symlink,
    _get_pointer_path,
    repo_folder_name,
)
from huggingface_hub.utils.sha import git_hash

from moedp import hub
from moedp.cli import main
from moedp.policy import CheckpointError, DiffusionPolicy
from moedp.run_folder import RunFolder, RunFolderError, open_run, resolve_checkpoint

from helpers import write_synthetic

RESULTS = Path(__file__).resolve().parents[1] / "results"
KEPT_RUN = RESULTS / "cpu_lowdim" / "table_cleanup" / "dp_mlp" / "seed0"  # real weights and a 50-episode eval
LFS_SUFFIXES = {".safetensors", ".hdf5", ".h5", ".npz"}  # the Hub's default .gitattributes: stored in LFS
PREDICT = """
import sys, numpy as np, torch
from moedp.policy import DiffusionPolicy
torch.set_num_threads(1)
policy = DiffusionPolicy.from_pretrained(sys.argv[1])
c, g = policy.config, torch.Generator().manual_seed(0)
obs = {k: policy.normalizer.unnormalize(k, torch.rand(1, c.n_obs_steps, d, generator=g) * 2 - 1)
       for k, d in c.encoder.lowdim.items()}
np.save(sys.argv[2], policy.predict_action(obs, generator=g).action.numpy())
"""


# --- an offline Hugging Face cache ---------------------------------------------------------------
def cache_repo(
    cache: Path, repo_id: str, folder: Path, repo_type: str = "model", revision: str = "main"
) -> Path:
    """Put `folder`'s files in the cache as snapshot_download leaves a downloaded repo, with the
    library's own functions: blobs/<etag> (sha256 for LFS files, git's sha1 otherwise),
    snapshots/<commit>/<path> relative symlinks to them, refs/<revision>, trees/<commit>.json."""
    storage = cache / repo_folder_name(repo_id=repo_id, repo_type=repo_type)
    entries, etags = {}, {}
    for path in sorted(p for p in folder.rglob("*") if p.is_file()):
        data, name = path.read_bytes(), path.relative_to(folder).as_posix()
        if path.suffix in LFS_SUFFIXES:
            sha = hashlib.sha256(data).hexdigest()
            pointer = f"version https://git-lfs.github.com/spec/v1\noid sha256:{sha}\nsize {len(data)}\n"
            entries[name] = TreeCacheEntry(
                size=len(data), blob_id=git_hash(pointer.encode()), lfs_sha256=sha, lfs_size=len(data)
            )
            etags[name] = sha
        else:
            entries[name] = TreeCacheEntry(size=len(data), blob_id=git_hash(data))
            etags[name] = entries[name].blob_id
    commit = hashlib.sha1(json.dumps({k: e.blob_id for k, e in entries.items()}).encode()).hexdigest()
    for name, etag in etags.items():
        blob = storage / "blobs" / etag
        blob.parent.mkdir(parents=True, exist_ok=True)
        blob.write_bytes((folder / name).read_bytes())
        pointer = _get_pointer_path(str(storage), commit, os.path.join(*name.split("/")))
        os.makedirs(os.path.dirname(pointer), exist_ok=True)
        _create_symlink(str(blob), pointer, new_blob=False)
    _cache_commit_hash_for_specific_revision(str(storage), revision, commit)
    write_tree_cache(str(storage), commit, entries)
    snapshot = storage / "snapshots" / commit
    # the library sees it as its own: scanned without complaint, found offline, its tree listing read back
    info = scan_cache_dir(cache)
    assert not info.warnings, info.warnings
    (repo,) = [r for r in info.repos if r.repo_id == repo_id and r.repo_type == repo_type]
    (rev,) = repo.revisions
    assert rev.commit_hash == commit and set(rev.refs) == {revision} and rev.nb_files == len(entries)
    found = snapshot_download(repo_id, repo_type=repo_type, cache_dir=cache, local_files_only=True)
    assert Path(found) == snapshot
    listed = get_cached_repo_tree(repo_id, repo_type=repo_type, cache_dir=cache)
    assert {f.path for f in listed} == set(entries)
    assert all(os.path.islink(snapshot / name) for name in entries)
    return snapshot


def tree(folder: Path) -> dict[str, bytes]:
    files = sorted(p for p in folder.rglob("*") if p.is_file())
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in files}


@pytest.fixture
def hf_cache(tmp_path, monkeypatch):
    """HF_HOME in tmp and HF_HUB_OFFLINE=1: in the environment for subprocesses, and in the
    library's constants for this process (it reads them once, at import)."""
    home = tmp_path / "hf"
    (home / "hub").mkdir(parents=True)
    monkeypatch.setenv("HF_HOME", str(home))
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.delenv("HF_HUB_CACHE", raising=False)
    monkeypatch.setattr(constants, "HF_HUB_CACHE", str(home / "hub"))
    monkeypatch.setattr(constants, "HF_HUB_OFFLINE", True)
    return home / "hub"


def moedp(args, cwd, timeout=240) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "moedp", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, "MUJOCO_GL": "egl"},
    )


# --- policies ------------------------------------------------------------------------------------
def test_a_pushed_policy_loads_by_repo_id_offline_and_predicts_the_same(hf_cache, tmp_path):
    local = KEPT_RUN / "checkpoints" / "latest" / "policy"
    policy = DiffusionPolicy.from_pretrained(local)
    folder = hub.build_policy_repo(policy, tmp_path / "push", "moedp-test/tc-policy")  # push_to_hub's folder
    assert sorted(tree(folder)) == ["README.md", "config.json", "model.safetensors"]
    card = (folder / "README.md").read_text()
    assert card.startswith("---\n") and "library_name: moedp" in card and "- robotics" in card
    assert 'DiffusionPolicy.from_pretrained("moedp-test/tc-policy")' in card and "| method | DP-MLP |" in card
    cache_repo(hf_cache, "moedp-test/tc-policy", folder)
    before = tree(hf_cache)

    out = tmp_path / "actions.npy"
    proc = subprocess.run(
        [sys.executable, "-c", PREDICT, "moedp-test/tc-policy", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    proc = subprocess.run(
        [sys.executable, "-c", PREDICT, str(local), str(tmp_path / "local.npy")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    np.testing.assert_array_equal(np.load(out), np.load(tmp_path / "local.npy"))  # the same weights exactly
    assert tree(hf_cache) == before  # reading wrote nothing into the cache

    # in this process too, and by an explicit revision
    loaded = DiffusionPolicy.from_pretrained("moedp-test/tc-policy@main")
    for (k, a), b in zip(loaded.state_dict().items(), policy.state_dict().values()):
        assert torch.equal(a, b), k


def test_a_repo_id_not_in_the_cache_is_one_line_naming_it(hf_cache, tmp_path):
    absent = r"^from_pretrained moedp-test/absent: .*model repo moedp-test/absent is not in the cache .* and "
    with pytest.raises(CheckpointError, match=absent + r"HF_HUB_OFFLINE=1 is set$"):
        DiffusionPolicy.from_pretrained("moedp-test/absent")
    proc = moedp(["eval", "--run", "moedp-test/absent", "--episodes", "1"], cwd=tmp_path)
    assert proc.returncode == 2  # a usage error: the --run given names nothing
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and proc.stdout == "", proc.stdout + proc.stderr
    assert "--run moedp-test/absent: no such local path" in lines[0]
    assert "HF_HUB_OFFLINE=1 is set" in lines[0] and not (tmp_path / "runs").exists()


def test_local_paths_stay_local(hf_cache, tmp_path, monkeypatch):
    assert hub.resolve_run(tmp_path) == tmp_path and hub.resolve_run("r") == Path("r")
    with pytest.raises(CheckpointError, match="config.json"):  # a missing local folder: the error as before
        DiffusionPolicy.from_pretrained(tmp_path / "nothing")
    assert RunFolder(tmp_path).out == tmp_path
    # org/name is a local folder when one exists there
    policy = DiffusionPolicy.from_pretrained(KEPT_RUN / "checkpoints" / "latest" / "policy")
    policy.save_pretrained(tmp_path / "org" / "name")
    monkeypatch.chdir(tmp_path)
    assert hub.resolve_pretrained("org/name") == Path("org/name")
    DiffusionPolicy.from_pretrained("org/name")
    # a missing folder under an existing one is a local typo, not a repo id (no Hub lookup) ...
    assert hub.resolve_run("org/nmae") == Path("org/nmae")
    assert hub.resolve_dataset("org/x.hdf5") == tmp_path / "org" / "x.hdf5"
    with pytest.raises(RunFolderError, match=r"^--run org/nmae: no config.json"):
        open_run("org/nmae").read_config()
    with pytest.raises(hub.HubError, match=r"^--run org/nmae@main: no such local path, and the Hugging Face"):
        hub.resolve_run("org/nmae@main")  # ... unless a revision says it is one


def test_pushing_needs_the_network_and_a_repo_id(hf_cache, tmp_path):
    policy = DiffusionPolicy.from_pretrained(KEPT_RUN / "checkpoints" / "latest" / "policy")
    with pytest.raises(
        hub.HubError, match=r"^push_to_hub org/name: HF_HUB_OFFLINE=1 is set; uploading needs the network$"
    ):
        policy.push_to_hub("org/name")
    with pytest.raises(hub.HubError, match="expected a Hugging Face repo id ORG/NAME"):
        policy.push_to_hub("just-a-name")
    with pytest.raises(hub.HubError, match="HF_HUB_OFFLINE=1"):
        hub.push_run(KEPT_RUN, "org/name")
    assert tree(hf_cache) == {}


# --- runs ----------------------------------------------------------------------------------------
def run_repo(hf_cache, tmp_path, repo_id="moedp-test/tc-run") -> Path:
    folder = hub.build_run_repo(KEPT_RUN, tmp_path / "push-run", repo_id)
    return cache_repo(hf_cache, repo_id, folder)


def test_a_pushed_run_holds_what_commands_read_and_a_card_with_its_figures(hf_cache, tmp_path, capsys):
    folder = hub.build_run_repo(KEPT_RUN, tmp_path / "push-run", "moedp-test/tc-run")
    assert "no best checkpoint" in capsys.readouterr().out  # the checkpoint rule, said as every command does
    assert sorted(tree(folder)) == [
        "README.md",
        "checkpoints/latest/policy/config.json",
        "checkpoints/latest/policy/model.safetensors",
        "config.json",
        "eval/final/eval.json",
        "summary.json",
    ]
    assert (
        tree(folder)["checkpoints/latest/policy/model.safetensors"]
        == (KEPT_RUN / "checkpoints/latest/policy/model.safetensors").read_bytes()
    )
    card = (folder / "README.md").read_text()
    final = json.loads((KEPT_RUN / "eval" / "final" / "eval.json").read_text())["summary"]
    for condition, s in final.items():  # the run's eval figures
        row = f"| final | {condition} | {s['episodes']} | {s['success_rate']:.0%} | {s['mean_steps']:.1f} |"
        assert row in card
    assert "| training data | `table_cleanup.hdf5` |" in card
    assert "/work/data" not in card.split("## Configuration")[0]  # no local path but in the config itself
    assert "| task | `table_cleanup` |" in card and "28000 optimiser steps" in card
    assert "moedp eval --run moedp-test/tc-run" in card
    assert '"method": "dp_mlp"' in card  # the run's config.json

    snapshot = cache_repo(hf_cache, "moedp-test/tc-run", folder)
    run = open_run("moedp-test/tc-run")
    assert run.path == snapshot and run.out == Path("runs/hub/moedp-test/tc-run")
    assert run.eval_dir("latest", "nominal") == Path("runs/hub/moedp-test/tc-run/eval/latest-nominal")
    assert resolve_checkpoint(run.path) == ("latest", snapshot / "checkpoints" / "latest" / "policy")
    assert RunFolder(run.path).out == run.out  # the same outputs whoever wraps the path again
    # DiffusionPolicy.from_pretrained on a run repo: the checkpoint rule
    assert hub.resolve_pretrained("moedp-test/tc-run") == snapshot / "checkpoints" / "latest" / "policy"


def test_eval_by_repo_id_writes_beside_not_into_the_cache(hf_cache, tmp_path):
    run_repo(hf_cache, tmp_path)
    before = tree(hf_cache)
    args = ["--episodes", "1", "--condition", "nominal", "--workers", "1", "--max-episode-steps", "16"]
    proc = moedp(["eval", "--run", "moedp-test/tc-run", *args], cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    out = tmp_path / "runs" / "hub" / "moedp-test" / "tc-run" / "eval" / "latest-nominal"
    assert f"wrote {out.relative_to(tmp_path) / 'eval.json'}" in proc.stdout
    report = json.loads((out / "eval.json").read_text())
    assert report["task"] == "table_cleanup" and report["episodes"][0]["steps"] == 16
    assert tree(hf_cache) == before
    # the same episode as from the local run folder
    local = moedp(["eval", "--run", str(KEPT_RUN), *args, "--out", str(tmp_path / "local")], cwd=tmp_path)
    assert local.returncode == 0, local.stdout + local.stderr
    mine = json.loads((tmp_path / "local" / "eval.json").read_text())["episodes"]

    def untimed(episodes):
        return [{k: v for k, v in e.items() if k != "seconds"} for e in episodes]

    assert untimed(report["episodes"]) == untimed(mine)


def test_a_policy_repo_is_not_a_run(hf_cache, tmp_path):
    policy = DiffusionPolicy.from_pretrained(KEPT_RUN / "checkpoints" / "latest" / "policy")
    folder = hub.build_policy_repo(policy, tmp_path / "p", "moedp-test/tc-policy")
    cache_repo(hf_cache, "moedp-test/tc-policy", folder)
    with pytest.raises(
        RunFolderError,
        match=r"--run moedp-test/tc-policy: the Hub repo holds a policy "
        r"folder .*give a policy as --checkpoint moedp-test/tc-policy",
    ):
        open_run("moedp-test/tc-policy")
    name, path = RunFolder(KEPT_RUN).resolve_checkpoint("moedp-test/tc-policy")  # --checkpoint org/name
    assert path == hub.resolve_run("moedp-test/tc-policy")


# --- datasets ------------------------------------------------------------------------------------
def test_dataset_repo_resolution(hf_cache, tmp_path):
    data = tmp_path / "data"
    write_synthetic(data / "demos.hdf5")
    one = cache_repo(hf_cache, "moedp-test/demos", data, repo_type="dataset")
    assert hub.resolve_dataset("moedp-test/demos") == one / "demos.hdf5"  # the repo's one hdf5
    write_synthetic(data / "more" / "other.hdf5")
    two = cache_repo(hf_cache, "moedp-test/two", data, repo_type="dataset")
    assert hub.resolve_dataset("moedp-test/two/more/other.hdf5") == two / "more" / "other.hdf5"
    with pytest.raises(
        hub.HubError,
        match=r"holds 2 hdf5 files \(demos.hdf5, more/other.hdf5\); name one: "
        r"--dataset moedp-test/two/FILE.hdf5$",
    ):
        hub.resolve_dataset("moedp-test/two")
    with pytest.raises(hub.HubError, match="has no file nope.hdf5"):
        hub.resolve_dataset("moedp-test/two/nope.hdf5")
    lerobot = tmp_path / "lerobot"
    (lerobot / "meta").mkdir(parents=True)
    (lerobot / "meta" / "info.json").write_text(json.dumps({"codebase_version": "v3.0"}))
    (lerobot / "data").mkdir()
    (lerobot / "data" / "episode.parquet").write_bytes(b"PAR1")
    lerobot_snapshot = cache_repo(hf_cache, "moedp-test/lerobot", lerobot, "dataset")
    assert hub.resolve_dataset("moedp-test/lerobot") == lerobot_snapshot  # the trainer converts the folder
    with pytest.raises(
        hub.HubError,
        match=r"^--dataset moedp-test/absent: .*dataset repo moedp-test/absent "
        r"is not in the cache .* and HF_HUB_OFFLINE=1 is set$",
    ):
        hub.resolve_dataset("moedp-test/absent")
    assert hub.resolve_dataset(str(data / "demos.hdf5")) == data / "demos.hdf5"  # a local file as before


def test_train_on_a_hub_dataset_then_analyze_the_pushed_run_by_id(hf_cache, tmp_path, monkeypatch, capsys):
    from test_train import TINY

    data = tmp_path / "data"
    write_synthetic(data / "demos.hdf5", lengths=(60, 50, 70))
    snapshot = cache_repo(hf_cache, "moedp-test/demos", data, repo_type="dataset")
    monkeypatch.chdir(tmp_path)
    with pytest.raises(
        SystemExit, match=r"^moedp train: error: --dataset moedp-test/nope: .* is not in the cache"
    ):
        main(["train", "--dataset", "moedp-test/nope", "--out", "run"])
    assert not (tmp_path / "run").exists()
    sets = [*TINY, "optim.max_steps=10", "log.tensorboard=false", "policy.moe.num_experts=4"]
    options = [a for s in sets for a in ("--set", s)]
    assert main(["train", "--dataset", "moedp-test/demos", "--out", "run", *options]) == 0
    config = json.loads((tmp_path / "run" / "config.json").read_text())
    assert config["data"]["dataset"] == str(snapshot / "demos.hdf5")  # the file in the cache

    folder = hub.build_run_repo(tmp_path / "run", tmp_path / "push", "moedp-test/moe-run")
    card = (folder / "README.md").read_text()
    assert "datasets:\n- moedp-test/demos" in card  # the Hub's metadata links the dataset
    link = "[moedp-test/demos](https://huggingface.co/datasets/moedp-test/demos)"
    assert f"{link} (commit {snapshot.name[:7]}" in card
    assert "| method | MoE-DP (4 experts, top-2) |" in card and "- mixture-of-experts" in card
    run_snapshot = cache_repo(hf_cache, "moedp-test/moe-run", folder)
    before = tree(hf_cache)
    capsys.readouterr()
    assert main(["analyze", "--run", "moedp-test/moe-run", "--timelines", "0"]) == 0
    outputs = tmp_path / "runs" / "hub" / "moedp-test" / "moe-run"
    assert (outputs / "analysis" / "analysis.json").is_file() and (outputs / "skill_map.json").is_file()
    assert tree(hf_cache) == before and not (run_snapshot / "skill_map.json").exists()
    assert open_run("moedp-test/moe-run").skill_map_path == Path("runs/hub/moedp-test/moe-run/skill_map.json")
