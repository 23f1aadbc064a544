"""The one grammar for evaluation conditions, accepted by train config (eval.conditions),
`moedp eval`, `moedp control`, `moedp demo`, `moedp analyze` and scripts/experiments.py:

    nominal               the task as demonstrated
    disturbed             one condition per disturbance object of the task: disturbed:<object>, ...
    both                  nominal, then those
    disturbed:<object>    that object is moved once mid-episode
    a,b,...               a comma list of the above (duplicates dropped, order kept)

`check_conditions` checks the spelling (no task needed, so before any long work starts);
`expand_conditions` turns it into the concrete condition names of one task.
"""

from __future__ import annotations

from collections.abc import Sequence

from moedp.errors import ConfigError

NOMINAL = "nominal"
DISTURBED = "disturbed"
BOTH = "both"
DISTURBED_PREFIX = "disturbed:"
CONDITION_GROUPS = (NOMINAL, DISTURBED, BOTH)
CONDITIONS_HELP = "nominal, disturbed (each disturbance object), both, disturbed:<object>, or a comma list"


class ConditionError(ConfigError):
    """A condition that does not follow the grammar or names no disturbance object of the task."""


def _terms(text: str) -> list[str]:
    terms = [t.strip() for t in str(text).split(",")]
    for term in terms:
        if term not in CONDITION_GROUPS and not (
            term.startswith(DISTURBED_PREFIX) and term[len(DISTURBED_PREFIX) :]
        ):
            where = f" in {text!r}" if term != str(text).strip() else ""
            raise ConditionError(f"unknown condition {term!r}{where}: expected {CONDITIONS_HELP}")
    return terms


def check_conditions(text: str) -> str:
    """`text` normalised (no spaces), or a ConditionError naming the bad term."""
    return ",".join(_terms(text))


def expand_conditions(text: str, disturbance_objects: Sequence[str], task: str = "the task") -> list[str]:
    """The concrete conditions `text` means for a task with these disturbance objects."""
    disturbed = [DISTURBED_PREFIX + obj for obj in disturbance_objects]
    names: list[str] = []
    for term in _terms(text):
        if term != NOMINAL and not disturbed:
            raise ConditionError(
                f"condition {term!r}: {task} has no disturbance objects; only 'nominal' is available"
            )
        if term.startswith(DISTURBED_PREFIX) and term not in disturbed:
            raise ConditionError(
                f"unknown condition {term!r} for {task}; expected one of "
                f"{', '.join([NOMINAL, *disturbed])} (or the groups {', '.join(CONDITION_GROUPS)})"
            )
        expanded = {NOMINAL: [NOMINAL], DISTURBED: disturbed, BOTH: [NOMINAL, *disturbed]}.get(term, [term])
        names += [name for name in expanded if name not in names]
    return names


def disturbed_object(condition: str) -> str | None:
    """The object a concrete condition disturbs (None for nominal)."""
    return None if condition == NOMINAL else condition[len(DISTURBED_PREFIX) :]
