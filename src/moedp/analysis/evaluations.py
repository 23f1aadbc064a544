"""Reading an evaluation folder (eval.json + routing.npz, schema in moedp.evaluation.records) as
routing records, one per condition."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from moedp.analysis import AnalysisError
from moedp.analysis.metrics import RoutingRecord
from moedp.evaluation.records import EVAL_FILE, ROUTING_FILE, episode_routing
from moedp.run_folder import RunFolder


@dataclass
class Evaluation:
    path: Path  # the folder
    meta: dict  # eval.json
    episodes: list[dict]  # eval.json's episode records, each with "routing": {key: array}

    @property
    def subtask_names(self) -> list[str]:
        return list(self.meta["subtask_names"])

    @property
    def conditions(self) -> list[str]:
        return list(self.meta["conditions"])

    def condition_episodes(self, condition: str) -> list[dict]:
        return [e for e in self.episodes if e["condition"] == condition]

    def record(self, condition: str | None = None) -> RoutingRecord | None:
        """All calls of a condition (every condition when None); None if it has no calls."""
        episodes = self.episodes if condition is None else self.condition_episodes(condition)
        records = [episode_record(e["routing"]) for e in episodes if len(e["routing"]["steps"])]
        return RoutingRecord.concatenate(records) if records else None


def episode_record(routing: dict[str, np.ndarray]) -> RoutingRecord:
    """The dominant expert of a call is the one with the largest weight actually applied
    (indices are ordered by weight), so a controller override counts as what ran."""
    weights = np.where(routing["indices"] >= 0, routing["weights"], -np.inf)
    dominant = np.take_along_axis(routing["indices"], weights.argmax(axis=1)[:, None], axis=1)[:, 0]
    return RoutingRecord(routing["probs"], dominant, routing["subtask"])


def load_evaluation(path: str | os.PathLike) -> Evaluation:
    path = Path(path)
    meta_path, routing_path = path / EVAL_FILE, path / ROUTING_FILE
    for p in (meta_path, routing_path):
        if not p.is_file():
            raise AnalysisError(
                f"--eval {path}: no {p.name}; expected a folder written by `moedp eval` "
                f"(eval.json + routing.npz)"
            )
    try:
        meta = json.loads(meta_path.read_text())
    except json.JSONDecodeError as err:
        raise AnalysisError(f"{meta_path}: not valid JSON ({err})") from None
    with np.load(routing_path) as npz:
        arrays = {k: npz[k] for k in npz.files}
    episodes = []
    for episode in meta.get("episodes", []):
        routing, missing = episode_routing(arrays, episode["index"])
        if missing:
            why = " (a DP evaluation has no router records)" if "steps" in routing else ""
            raise AnalysisError(
                f"{routing_path}: missing {', '.join(missing)}{why}; the analysis needs an MoE-DP evaluation"
            )
        episodes.append({**episode, "routing": routing})
    if not episodes:
        raise AnalysisError(f"{meta_path}: no episodes")
    return Evaluation(path, meta, episodes)


def latest_evaluation(run_dir: str | os.PathLike) -> Path | None:
    """The most recently written RUN/eval/* folder holding eval.json and routing.npz, if any."""
    found = [
        p
        for p in RunFolder(run_dir).eval_root.glob("*")
        if (p / EVAL_FILE).is_file() and (p / ROUTING_FILE).is_file()
    ]
    return max(found, key=lambda p: (p / EVAL_FILE).stat().st_mtime) if found else None
