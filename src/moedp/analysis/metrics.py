"""Skill-decomposition metrics of a routing record (pure numpy; paper Sec. III-C, IV-E).

A routing record is one row per router call (a policy call in a rollout, or a demo step):

    probs     (M, N) router probabilities
    dominant  (M,)   the expert that carried the call: the one with the largest weight actually
                     applied (the router's argmax, unless a controller overrode it)
    subtask   (M,)   subtask label; rows outside [0, S) (e.g. the simulator's "all done" index S)
                     count for utilisation and entropy but not for the subtask statistics

Metrics:
    utilisation    (N,) share of calls each expert is dominant in
    mean_entropy   mean over calls of -sum_i p_i ln p_i, in nats (and divided by ln N in [0, 1])
    co_occurrence  (N, S) counts: calls with dominant expert e in subtask s
    purity         sum_e max_s C[e, s] / sum C: the share of each expert's calls that fall in its
                   most frequent subtask, weighted by the expert's number of calls
    purity_chance  max_s p(s): the purity (for many calls) of experts assigned independently of the
                   subtask, the baseline to read purity against
    nmi            normalised mutual information between dominant expert E and subtask S with
                   arithmetic-mean normalisation, I(E; S) / ((H(E) + H(S)) / 2) (sklearn's default).
                   1 for a one-to-one expert/subtask correspondence, ~0 for independent ones.
                   When both E and S are constant it is 1 (sklearn's convention: the two
                   partitions are identical); when only one is, it is 0.

Purity alone rewards one expert per call (trivially 1 with N >= M); NMI also penalises a subtask
split over many experts, so the two are reported together.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class RoutingRecord:
    probs: np.ndarray  # (M, N) float
    dominant: np.ndarray  # (M,) int
    subtask: np.ndarray  # (M,) int

    def __post_init__(self) -> None:
        self.probs = np.asarray(self.probs, dtype=np.float64)
        self.dominant = np.asarray(self.dominant, dtype=np.int64)
        self.subtask = np.asarray(self.subtask, dtype=np.int64)
        if self.probs.ndim != 2:
            raise ValueError(f"routing record: probs must be (M, N), got shape {self.probs.shape}")
        m, n = self.probs.shape
        if self.dominant.shape != (m,) or self.subtask.shape != (m,):
            raise ValueError(
                f"routing record: dominant {self.dominant.shape} and subtask {self.subtask.shape} "
                f"must both be ({m},) like the rows of probs"
            )
        if m and (self.dominant.min() < 0 or self.dominant.max() >= n):
            raise ValueError(
                f"routing record: dominant experts must lie in [0, {n}), got "
                f"[{self.dominant.min()}, {self.dominant.max()}]"
            )

    @property
    def num_experts(self) -> int:
        return self.probs.shape[1]

    @classmethod
    def concatenate(cls, records: list["RoutingRecord"]) -> "RoutingRecord":
        if not records:
            raise ValueError("routing record: nothing to concatenate")
        return cls(
            np.concatenate([r.probs for r in records]),
            np.concatenate([r.dominant for r in records]),
            np.concatenate([r.subtask for r in records]),
        )


def utilisation(dominant: np.ndarray, num_experts: int) -> np.ndarray:
    counts = np.bincount(np.asarray(dominant, dtype=np.int64), minlength=num_experts).astype(np.float64)
    return counts / max(counts.sum(), 1.0)


def mean_entropy(probs: np.ndarray) -> float:
    """Mean router entropy in nats; 0 for a record without rows."""
    p = np.asarray(probs, dtype=np.float64)
    if len(p) == 0:
        return 0.0
    # 0 ln 0 = 0: where() avoids log(0) warnings
    terms = np.where(p > 0, p * np.log(np.where(p > 0, p, 1.0)), 0.0)
    return float(-terms.sum(axis=1).mean())


def co_occurrence(
    dominant: np.ndarray, subtask: np.ndarray, num_experts: int, num_subtasks: int
) -> np.ndarray:
    """(N, S) int64 counts; rows with a subtask label outside [0, S) are left out."""
    dominant, subtask = np.asarray(dominant, dtype=np.int64), np.asarray(subtask, dtype=np.int64)
    labelled = (subtask >= 0) & (subtask < num_subtasks)
    flat = dominant[labelled] * num_subtasks + subtask[labelled]
    return np.bincount(flat, minlength=num_experts * num_subtasks).reshape(num_experts, num_subtasks)


def purity(counts: np.ndarray) -> float:
    """Size-weighted purity of the experts (rows) w.r.t. subtasks (columns); 0 when empty."""
    counts = np.asarray(counts, dtype=np.float64)
    total = counts.sum()
    return float(counts.max(axis=1).sum() / total) if total > 0 else 0.0


def _entropy(p: np.ndarray) -> float:
    p = p[p > 0]
    return float(-(p * np.log(p)).sum())


def mutual_information(counts: np.ndarray) -> float:
    """I(E; S) in nats from a contingency table."""
    joint = np.asarray(counts, dtype=np.float64)
    total = joint.sum()
    if total == 0:
        return 0.0
    joint = joint / total
    outer = joint.sum(axis=1, keepdims=True) * joint.sum(axis=0, keepdims=True)
    nz = joint > 0
    return float(max((joint[nz] * np.log(joint[nz] / outer[nz])).sum(), 0.0))  # clip rounding below 0


def nmi(counts: np.ndarray) -> float:
    """Arithmetic-mean normalised mutual information of a contingency table (see module doc)."""
    joint = np.asarray(counts, dtype=np.float64)
    if joint.sum() == 0:
        return 0.0
    h_rows, h_cols = _entropy(joint.sum(axis=1) / joint.sum()), _entropy(joint.sum(axis=0) / joint.sum())
    if h_rows == 0 and h_cols == 0:
        return 1.0
    if h_rows == 0 or h_cols == 0:
        return 0.0
    return float(min(mutual_information(joint) / ((h_rows + h_cols) / 2), 1.0))


def summarize(record: RoutingRecord, num_subtasks: int) -> dict:
    """Every metric of a record, JSON-ready (lists and floats)."""
    n = record.num_experts
    counts = co_occurrence(record.dominant, record.subtask, n, num_subtasks)
    entropy = mean_entropy(record.probs)
    return {
        "calls": int(len(record.dominant)),
        "labelled_calls": int(counts.sum()),
        "utilisation": utilisation(record.dominant, n).tolist(),
        "experts_used": int((np.bincount(record.dominant, minlength=n) > 0).sum()),
        "mean_entropy": entropy,
        "mean_entropy_normalised": entropy / np.log(n) if n > 1 else 0.0,
        "co_occurrence": counts.tolist(),
        "purity": purity(counts),
        "purity_chance": float(counts.sum(axis=0).max() / counts.sum()) if counts.sum() else 0.0,
        "nmi": nmi(counts),
    }
