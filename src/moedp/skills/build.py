"""Building a run's skill map from its demos (the map itself, and its file: moedp.skills.skill_map)."""

from __future__ import annotations

import os

from moedp.analysis.demos import route_run_demos
from moedp.analysis.metrics import co_occurrence
from moedp.run_folder import RunFolder
from moedp.skills.skill_map import DEFAULT_SHARE_THRESHOLD, SkillMap, skill_map_from_counts


def build_skill_map(
    run_dir: str | os.PathLike,
    checkpoint: str | None = None,
    share_threshold: float = DEFAULT_SHARE_THRESHOLD,
) -> SkillMap:
    """Route every demo step of the run's dataset through its policy and summarise (CPU, seconds
    for a low-dim policy). checkpoint: by the run folder's checkpoint rule."""
    routing = route_run_demos(run_dir, checkpoint)
    record = routing.record()
    counts = co_occurrence(record.dominant, record.subtask, record.num_experts, len(routing.subtask_names))
    return skill_map_from_counts(
        counts,
        routing.subtask_names,
        share_threshold,
        task=routing.task,
        source="demos",
        checkpoint=routing.checkpoint,
    )


def load_or_build_skill_map(run_dir: str | os.PathLike, checkpoint: str | None = None) -> SkillMap:
    """RUN/skill_map.json if it exists, else `build_skill_map(RUN)` (not written to disk)."""
    path = RunFolder(run_dir).skill_map_path
    return SkillMap.load(path) if path.is_file() else build_skill_map(run_dir, checkpoint)
