"""The finite-value check at the policy's boundaries: no NaN, inf or absurdly large number goes
into a prediction or comes out of one (a robot must never be sent one)."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch

from moedp.errors import MoedpError

# Far beyond any position, angle, velocity or force a robot reports (in SI units) and any action
# it takes, far below float32's 3.4e38: a value past it is a fault (an uninitialised buffer, a
# unit bug, a corrupted message), and normalised it would swamp everything else.
MAX_ABS_VALUE = 1e6


class NonFiniteError(MoedpError, ValueError):
    """An observation or action holding NaN, inf or a value beyond +-MAX_ABS_VALUE."""


def check_finite(
    values: Mapping[str, torch.Tensor | np.ndarray], what: str, max_abs: float = MAX_ABS_VALUE
) -> None:
    """Raise NonFiniteError naming the first key of `values` with a value that is NaN, inf or
    beyond +-max_abs (integer arrays, e.g. uint8 camera frames, are always fine)."""
    for key, value in values.items():
        if isinstance(value, np.ndarray):
            if value.dtype.kind != "f" or bool(np.all(np.abs(value) <= max_abs)):  # False for NaN
                continue
            bad = ~(np.abs(value) <= max_abs)
            index, first = np.argwhere(bad)[0], value[bad][0]
        else:
            if not value.is_floating_point() or bool((value.abs() <= max_abs).all()):
                continue
            bad = ~(value.abs() <= max_abs)
            index, first = bad.nonzero()[0].tolist(), value[bad][0].item()
        raise NonFiniteError(
            f"{what} {key!r}: {int(bad.sum())} value(s) NaN, inf or beyond +-{max_abs:g} "
            f"(first {float(first)!r} at index {list(map(int, index))})"
        )
