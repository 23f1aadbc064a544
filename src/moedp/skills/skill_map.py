"""Skill summarisation: which experts carry which subtask, and which phase each expert serves.

Built from the co-occurrence of dominant expert and subtask label over routed demo steps (the
paper's "skill summarisation" stage, Fig. 4, done from routing statistics instead of a VLM).
Controllers read it to pick the expert(s) to force for a subtask:

    from moedp.skills.build import load_or_build_skill_map    # builds it from demos when RUN has none
    skills = load_or_build_skill_map("runs/tc_moe")       # runs/tc_moe/skill_map.json, else built from demos
    skills.experts_for("pick_red_cube")                   # [5, 11]: ranked, at least one
    skills.shares_for("pick_red_cube")                    # {5: 0.83, 11: 0.12}
    skills.phase_of(5)                                    # "pick_red_cube" (None: never dominant)

skill_map.json (written by `moedp analyze` into the run folder; `SkillMap.to_json` / `from_json`):

    {
      "format": "moedp-skill-map/1",
      "task": "table_cleanup" | null,
      "source": "demos",                 where the routing statistics came from
      "checkpoint": "best" | "latest" | null,
      "num_experts": 16,
      "share_threshold": 0.1,
      "subtask_names": ["pick_red_cube", ...],
      "subtasks": [                      one per subtask, in task order
        {"index": 0, "name": "pick_red_cube", "calls": 812,
         "experts": [5, 11],             experts whose share >= share_threshold, largest first;
                                         always at least the top one (empty only if calls == 0)
         "shares": [0.83, 0.12]}         share of the subtask's calls in which that expert dominated
      ],
      "experts": [                       one per expert, index order
        {"expert": 5, "calls": 700,      calls in which it dominated (labelled calls only)
         "phase": "pick_red_cube",       the subtask it dominates most often; null if calls == 0
         "phase_index": 0 | null,
         "share": 0.97}                  share of its calls that fall in that phase (0 if calls == 0)
      ]
    }
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from moedp.atomic import atomic_path
from moedp.errors import RunFolderError

FORMAT = "moedp-skill-map/1"
DEFAULT_SHARE_THRESHOLD = 0.1


class SkillMapError(RunFolderError):
    """A skill map file that is missing, malformed, or asked about an unknown subtask/expert."""


@dataclass
class SubtaskSkill:
    index: int
    name: str
    calls: int
    experts: list[int]
    shares: list[float]


@dataclass
class ExpertPhase:
    expert: int
    calls: int
    phase: str | None
    phase_index: int | None
    share: float


@dataclass
class SkillMap:
    num_experts: int
    subtask_names: list[str]
    subtasks: list[SubtaskSkill]
    experts: list[ExpertPhase]
    share_threshold: float = DEFAULT_SHARE_THRESHOLD
    task: str | None = None
    source: str = "demos"
    checkpoint: str | None = None
    format: str = field(default=FORMAT)

    # -- queries ----------------------------------------------------------------------------------
    def subtask(self, subtask: str | int) -> SubtaskSkill:
        """The entry of a subtask, by name or index."""
        if isinstance(subtask, (int, np.integer)):
            if not 0 <= subtask < len(self.subtasks):
                raise SkillMapError(f"subtask index {subtask} out of range [0, {len(self.subtasks)})")
            return self.subtasks[int(subtask)]
        for entry in self.subtasks:
            if entry.name == subtask:
                return entry
        raise SkillMapError(f"unknown subtask {subtask!r}; the skill map has {', '.join(self.subtask_names)}")

    def experts_for(self, subtask: str | int) -> list[int]:
        """Experts that carry the subtask, largest share first."""
        return list(self.subtask(subtask).experts)

    def shares_for(self, subtask: str | int) -> dict[int, float]:
        entry = self.subtask(subtask)
        return dict(zip(entry.experts, entry.shares))

    def phase_of(self, expert: int) -> str | None:
        if not 0 <= expert < self.num_experts:
            raise SkillMapError(f"expert {expert} out of range [0, {self.num_experts})")
        return self.experts[expert].phase

    # -- persistence ------------------------------------------------------------------------------
    def to_json(self) -> str:
        data = asdict(self)
        ordered = {
            "format": data.pop("format"),
            "task": data.pop("task"),
            "source": data.pop("source"),
            "checkpoint": data.pop("checkpoint"),
            "num_experts": data.pop("num_experts"),
            "share_threshold": data.pop("share_threshold"),
            **data,
        }
        return json.dumps(ordered, indent=2) + "\n"

    @classmethod
    def from_json(cls, text: str, source: str = "skill map") -> "SkillMap":
        """Parse `to_json`'s output; `source` (e.g. the file path) names the input in errors."""
        try:
            data = json.loads(text)
        except json.JSONDecodeError as err:
            raise SkillMapError(f"{source}: not valid JSON ({err})") from None
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            found = data.get("format") if isinstance(data, dict) else type(data).__name__
            raise SkillMapError(f"{source}: format {found!r}, expected {FORMAT!r}")
        try:
            data["subtasks"] = [SubtaskSkill(**s) for s in data["subtasks"]]
            data["experts"] = [ExpertPhase(**e) for e in data["experts"]]
            skills = cls(**data)
        except (KeyError, TypeError) as err:
            raise SkillMapError(
                f"{source}: missing or unexpected field ({err}); see moedp.skills.skill_map"
            ) from None
        if len(skills.experts) != skills.num_experts or len(skills.subtasks) != len(skills.subtask_names):
            raise SkillMapError(
                f"{source}: {len(skills.experts)} expert entries for num_experts={skills.num_experts}, "
                f"{len(skills.subtasks)} subtask entries for {len(skills.subtask_names)} subtask_names"
            )
        return skills

    def save(self, path: str | os.PathLike) -> Path:
        path = Path(path)
        with atomic_path(path) as tmp:
            tmp.write_text(self.to_json())
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> "SkillMap":
        path = Path(path)
        if not path.is_file():
            raise SkillMapError(
                f"{path}: no skill map; make it with `moedp analyze --run RUN` "
                f"or moedp.skills.build.build_skill_map(RUN)"
            )
        return cls.from_json(path.read_text(), source=str(path))


def skill_map_from_counts(
    counts: np.ndarray, subtask_names: list[str], share_threshold: float = DEFAULT_SHARE_THRESHOLD, **meta
) -> SkillMap:
    """Build the map from an (N experts, S subtasks) dominant-expert co-occurrence count matrix.

    meta: task, source, checkpoint (recorded as given).
    """
    counts = np.asarray(counts, dtype=np.int64)
    if counts.ndim != 2 or counts.shape[1] != len(subtask_names):
        raise ValueError(
            f"counts must be (num_experts, {len(subtask_names)}) for subtasks {subtask_names}, "
            f"got shape {counts.shape}"
        )
    if not 0 <= share_threshold <= 1:
        raise ValueError(f"share_threshold must be in [0, 1], got {share_threshold}")
    subtasks = []
    for s, name in enumerate(subtask_names):
        column = counts[:, s]
        calls = int(column.sum())
        experts, shares = [], []
        if calls:
            order = np.argsort(-column, kind="stable")  # ties: lower expert index first
            for rank, e in enumerate(order):
                share = column[e] / calls
                if column[e] == 0 or (rank > 0 and share < share_threshold):
                    break
                experts.append(int(e))
                shares.append(round(float(share), 6))
        subtasks.append(SubtaskSkill(s, name, calls, experts, shares))
    experts = []
    for e, row in enumerate(counts):
        calls = int(row.sum())
        if calls:
            phase_index = int(row.argmax())
            experts.append(
                ExpertPhase(
                    e,
                    calls,
                    subtask_names[phase_index],
                    phase_index,
                    round(float(row[phase_index] / calls), 6),
                )
            )
        else:
            experts.append(ExpertPhase(e, 0, None, None, 0.0))
    return SkillMap(
        num_experts=counts.shape[0],
        subtask_names=list(subtask_names),
        subtasks=subtasks,
        experts=experts,
        share_threshold=share_threshold,
        **meta,
    )
