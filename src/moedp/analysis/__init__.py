"""Skill-decomposition analysis of MoE-DP runs (`moedp analyze`; paper Sec. III-C, IV-E).

metrics.py  utilisation, router entropy, expert x subtask co-occurrence, purity, NMI (numpy only)
demos.py    the trained encoder + router over every demonstration step, offline
plots.py    activation timelines, co-occurrence matrix, utilisation bars (PNG)
overlay.py  rollout videos with the dominant expert and the subtask drawn on every frame
analyze.py  the whole analysis of a run, as `moedp analyze` runs it
"""

from moedp.errors import MoedpError


class AnalysisError(MoedpError, ValueError):
    """A run, option or file the analysis cannot use; the message names it and what was expected."""
