"""`moedp inspect FILE`: what a demonstration file holds, before you train on it.

    moedp inspect data/hammer_cleanup.hdf5          ours, robomimic or MimicGen hdf5
    moedp inspect ~/lerobot/so100_pick              a LeRobot v3 folder (what `moedp train` would import)

Prints demos and steps, each observation key with its per-step shape and dtype, the action
size and per-dimension range, env_args, filter keys, and subtask labels / MimicGen
datagen_info when present. Reads only shapes and actions, so image files inspect quickly.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("path", type=Path, help="hdf5 file, or a LeRobot v3 dataset folder (with meta/info.json)")


def run(args: argparse.Namespace) -> int:
    from moedp.data.hdf5 import DatasetError
    from moedp.data.lerobot import is_lerobot_folder

    try:
        lines = inspect_lerobot(args.path) if is_lerobot_folder(args.path) else inspect_hdf5(args.path)
    except (DatasetError, FileNotFoundError) as err:
        raise SystemExit(f"moedp inspect: {err}") from None
    print("\n".join(lines))
    return 0


def hdf5_summary(path: str | Path) -> dict[str, Any]:
    """The facts `inspect` prints, as a dict (tests and scripts use it)."""
    import numpy as np

    from moedp.data.hdf5 import DatasetError, DemoFile

    with DemoFile(path) as f:
        demos = f.demos
        data = f._file["data"]
        first = data[demos[0]]
        if "obs" not in first or "actions" not in first:
            raise DatasetError(f"{path}: 'data/{demos[0]}' lacks obs or actions; expected a robomimic-layout file")
        obs = {k: {"shape": list(v.shape[1:]), "dtype": str(v.dtype)} for k, v in first["obs"].items()}
        lengths, low, high = [], None, None
        for name in demos:
            actions = data[name]["actions"][()]
            lengths.append(len(actions))
            low = actions.min(0) if low is None else np.minimum(low, actions.min(0))
            high = actions.max(0) if high is None else np.maximum(high, actions.max(0))
        summary: dict[str, Any] = {
            "path": str(path), "demos": len(demos), "steps": int(sum(lengths)),
            "length": {"min": min(lengths), "mean": float(np.mean(lengths)), "max": max(lengths)},
            "obs": obs, "action_dim": int(first["actions"].shape[1]),
            "action_min": low.tolist(), "action_max": high.tolist(),
            "env_args": _json_attr(data, "env_args"),
            "masks": {k: len(v) for k, v in f._file["mask"].items()} if "mask" in f._file else {},
            "per_step": sorted(k for k in first if k not in ("obs", "next_obs")),
        }
        names = _json_attr(data, "subtask_names")
        if names is not None and all("subtask" in data[d] for d in demos):
            counts = np.zeros(len(names), dtype=np.int64)
            for d in demos:
                counts += np.bincount(data[d]["subtask"][()], minlength=len(names))[: len(names)]
            summary["subtasks"] = dict(zip(names, counts.tolist()))
        if "datagen_info" in first:
            summary["datagen_info"] = sorted(_dataset_names(first["datagen_info"]))
    return summary


def inspect_hdf5(path: Path) -> list[str]:
    s = hdf5_summary(path)
    lines = [f"{s['path']}: {s['demos']} demos, {s['steps']} steps "
             f"(length {s['length']['min']} / {s['length']['mean']:.1f} / {s['length']['max']} min/mean/max)",
             "obs (per step):"]
    width = max(len(k) for k in s["obs"])
    lines += [f"  {k:<{width}}  {tuple(v['shape'])}  {v['dtype']}" for k, v in s["obs"].items()]
    ranges = ", ".join(f"[{lo:.3g}, {hi:.3g}]" for lo, hi in zip(s["action_min"], s["action_max"]))
    lines += [f"actions: ({s['action_dim']},) per step, range per dim {ranges}",
              f"per-step arrays: {', '.join(s['per_step'])}",
              f"filter keys: {', '.join(f'{k} ({n})' for k, n in s['masks'].items()) or 'none'}",
              f"env_args: {json.dumps(s['env_args'], sort_keys=True) if s['env_args'] is not None else 'none'}"]
    if "subtasks" in s:
        lines.append("subtasks (steps labelled): " + ", ".join(f"{k} ({n})" for k, n in s["subtasks"].items()))
    else:
        lines.append("subtasks: no moedp labels (data.attrs['subtask_names'] + per-demo 'subtask')")
    if "datagen_info" in s:
        lines.append(f"datagen_info (MimicGen): {', '.join(s['datagen_info'])}")
    return lines


def inspect_lerobot(folder: Path) -> list[str]:
    from moedp.data.lerobot import INDEX_FEATURES, LeRobotFolder, default_key

    meta = LeRobotFolder(folder)
    lengths = [int(e["length"]) for e in meta.episodes]
    lines = [f"{folder}: LeRobot {meta.info['codebase_version']}, robot {meta.info.get('robot_type')}, "
             f"{len(lengths)} episodes, {sum(lengths)} frames at {meta.fps:g} fps",
             "features (-> moedp key when imported):"]
    for key, feature in meta.features.items():
        if key in INDEX_FEATURES:
            continue
        target = ("actions" if key == "action" else default_key(key) if key.startswith("observation.") else "-")
        lines.append(f"  {key}  {tuple(feature.get('shape', ()))}  {feature.get('dtype')}  -> {target}")
    tasks = [meta.tasks[i] for i in sorted(meta.tasks)]
    lines.append(f"tasks ({len(tasks)}): {'; '.join(tasks[:10])}{' ...' if len(tasks) > 10 else ''}")
    return lines


def _json_attr(group, name: str) -> Any:
    if name not in group.attrs:
        return None
    try:
        return json.loads(group.attrs[name])
    except (TypeError, json.JSONDecodeError):
        return str(group.attrs[name])


def _dataset_names(group, prefix: str = "") -> list[str]:
    import h5py

    names = []
    for key, item in group.items():
        if isinstance(item, h5py.Group):
            names += _dataset_names(item, f"{prefix}{key}/")
        else:
            names.append(prefix + key)
    return names
