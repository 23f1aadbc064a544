"""`moedp inspect FILE`: what a demonstration file holds, before you train on it.

    moedp inspect data/hammer_cleanup.hdf5          ours, robomimic or MimicGen hdf5
    moedp inspect ~/lerobot/so100_pick              a LeRobot v3 folder (what `moedp train` would import)

Prints demos and steps, each observation key with its per-step shape and dtype, the action
size and per-dimension range, env_args, filter keys, and subtask labels / MimicGen
datagen_info when present. Reads only shapes and actions, so image files inspect quickly.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from moedp.data.hdf5 import DatasetError, DemoFile
from moedp.data.lerobot import ACTION_FEATURE, INDEX_FEATURES, LeRobotFolder, default_key, read_parquet


def hdf5_summary(path: str | Path) -> dict[str, Any]:
    """The facts `inspect` prints, as a dict (tests and scripts use it)."""
    with DemoFile(path) as f:
        demos = f.demos
        data = f._file["data"]
        first = data[demos[0]]
        if "obs" not in first or "actions" not in first:
            raise DatasetError(
                f"{path}: 'data/{demos[0]}' lacks obs or actions; expected a robomimic-layout file"
            )
        obs = {k: {"shape": list(v.shape[1:]), "dtype": str(v.dtype)} for k, v in first["obs"].items()}
        lengths, low, high = [], None, None
        for name in demos:
            actions = data[name]["actions"][()]
            lengths.append(len(actions))
            low = actions.min(0) if low is None else np.minimum(low, actions.min(0))
            high = actions.max(0) if high is None else np.maximum(high, actions.max(0))
        summary: dict[str, Any] = {
            "path": str(path),
            "demos": len(demos),
            "steps": int(sum(lengths)),
            "length": {"min": min(lengths), "mean": float(np.mean(lengths)), "max": max(lengths)},
            "obs": obs,
            "action_dim": int(first["actions"].shape[1]),
            "action_min": low.tolist(),
            "action_max": high.tolist(),
            "env_args": _json_attr(data, "env_args"),
            "masks": {k: len(v) for k, v in f._file["mask"].items()} if "mask" in f._file else {},
            "per_step": sorted(k for k in first if k not in ("obs", "next_obs")),
        }
        try:
            names = f.subtask_names
            counts = np.zeros(len(names), dtype=np.int64)
            for d in demos:
                counts += np.bincount(f.subtask_labels(d), minlength=len(names))[: len(names)]
            summary["subtasks"] = dict(zip(names, counts.tolist()))
            summary["subtask_source"] = (
                "subtask" if all("subtask" in data[d] for d in demos) else "term_signals"
            )
        except DatasetError:  # no labels: a plain robomimic file
            pass
        if "datagen_info" in first:
            summary["datagen_info"] = sorted(_dataset_names(first["datagen_info"]))
    return summary


def inspect_hdf5(path: Path) -> list[str]:
    s = hdf5_summary(path)
    lines = [
        f"{s['path']}: {s['demos']} demos, {s['steps']} steps "
        f"(length {s['length']['min']} / {s['length']['mean']:.1f} / {s['length']['max']} min/mean/max)",
        "obs (per step):",
    ]
    width = max(len(k) for k in s["obs"])
    lines += [f"  {k:<{width}}  {tuple(v['shape'])}  {v['dtype']}" for k, v in s["obs"].items()]
    lines += [
        f"actions: ({s['action_dim']},) per step, range per dim {_ranges(s)}",
        f"per-step arrays: {', '.join(s['per_step'])}",
        f"filter keys: {', '.join(f'{k} ({n})' for k, n in s['masks'].items()) or 'none'}",
        f"env_args: {json.dumps(s['env_args'], sort_keys=True) if s['env_args'] is not None else 'none'}",
    ]
    if "subtasks" in s:
        source = "" if s["subtask_source"] == "subtask" else ", from datagen_info/subtask_term_signals"
        lines.append(
            f"subtasks (steps labelled{source}): " + ", ".join(f"{k} ({n})" for k, n in s["subtasks"].items())
        )
    else:
        lines.append("subtasks: none (no per-demo 'subtask' labels nor MimicGen subtask_term_signals)")
    if "datagen_info" in s:
        lines.append(f"datagen_info (MimicGen): {', '.join(s['datagen_info'])}")
    return lines


def lerobot_summary(folder: str | Path) -> dict[str, Any]:
    """`hdf5_summary`'s facts for a LeRobot v3 folder, plus each feature's moedp key after import."""
    meta = LeRobotFolder(folder)
    lengths = [int(e["length"]) for e in meta.episodes]
    action = meta.feature(ACTION_FEATURE)
    low = high = None
    for path in sorted({meta.data_file(e) for e in meta.episodes}):
        if not path.is_file():
            raise DatasetError(f"{path}: data file not found (from info.json data_path)")
        column = read_parquet(path, [ACTION_FEATURE])[ACTION_FEATURE].combine_chunks()
        flat = column.flatten() if hasattr(column, "flatten") else column  # (fixed-size) list per frame
        values = flat.to_numpy(zero_copy_only=False).astype(np.float64).reshape(len(column), -1)
        low = values.min(0) if low is None else np.minimum(low, values.min(0))
        high = values.max(0) if high is None else np.maximum(high, values.max(0))
    features = {}
    for key, feature in meta.features.items():
        if key in INDEX_FEATURES:
            continue
        target = (
            "actions"
            if key == ACTION_FEATURE
            else default_key(key)
            if key.startswith("observation.")
            else None
        )
        features[key] = {
            "shape": list(feature.get("shape") or []),
            "dtype": feature.get("dtype"),
            "key": target,
        }
    return {
        "path": str(folder),
        "format": f"LeRobot {meta.info['codebase_version']}",
        "robot_type": meta.info.get("robot_type"),
        "fps": meta.fps,
        "demos": len(lengths),
        "steps": int(sum(lengths)),
        "length": {"min": min(lengths), "mean": float(np.mean(lengths)), "max": max(lengths)},
        "features": features,
        "action_dim": int(np.prod(action.get("shape") or [1])),
        "action_min": low.tolist(),
        "action_max": high.tolist(),
        "tasks": [meta.tasks[i] for i in sorted(meta.tasks)],
    }


def inspect_lerobot(folder: Path) -> list[str]:
    s = lerobot_summary(folder)
    lines = [
        f"{s['path']}: {s['format']}, robot {s['robot_type']}, {s['demos']} episodes, {s['steps']} frames at "
        f"{s['fps']:g} fps (length {s['length']['min']} / {s['length']['mean']:.1f} / {s['length']['max']} "
        "min/mean/max)",
        "features (-> moedp key when imported):",
    ]
    width = max(len(k) for k in s["features"])
    lines += [
        f"  {k:<{width}}  {tuple(v['shape'])}  {v['dtype']}  -> {v['key'] or '-'}"
        for k, v in s["features"].items()
    ]
    lines.append(f"actions: ({s['action_dim']},) per step, range per dim {_ranges(s)}")
    tasks = s["tasks"]
    lines.append(f"tasks ({len(tasks)}): {'; '.join(tasks[:10])}{' ...' if len(tasks) > 10 else ''}")
    lines.append(
        "subtasks: one per episode unless `moedp train --set data.subtask_column=COLUMN` names a per-frame "
        "label column"
    )
    return lines


def _ranges(summary: dict[str, Any]) -> str:
    return ", ".join(f"[{lo:.3g}, {hi:.3g}]" for lo, hi in zip(summary["action_min"], summary["action_max"]))


def _json_attr(group, name: str) -> Any:
    if name not in group.attrs:
        return None
    try:
        return json.loads(group.attrs[name])
    except (TypeError, json.JSONDecodeError):
        return str(group.attrs[name])


def _dataset_names(group, prefix: str = "") -> list[str]:
    names = []
    for key, item in group.items():
        if isinstance(item, h5py.Group):
            names += _dataset_names(item, f"{prefix}{key}/")
        else:
            names.append(prefix + key)
    return names
