"""The settings of asynchronous inference (moedp.policy.runner), torch-free so that commands
can check them before anything loads."""

from __future__ import annotations

BLENDS = ("replace", "crossfade")
BLEND_HELP = (
    "how a chunk that arrives while the last one still has actions queued takes over: replace "
    "(the new chunk's actions from this step on) or crossfade (a linear ramp from the queued "
    "actions to the new ones over the steps both cover)"
)


def actions_ahead(config) -> int:
    """How many of a chunk's actions are for the newest observation's step and after it:
    horizon - n_obs_steps + 1. The most a chunk can execute (`moedp eval --n-action-steps`)."""
    return config.horizon - config.n_obs_steps + 1


def max_prefetch(config) -> int:
    """The largest `prefetch` a policy allows: prefetching keeps n_action_steps + prefetch + 1 of
    a chunk's actions_ahead."""
    return actions_ahead(config) - config.n_action_steps - 1


def check_prefetch(prefetch: int, blend: str, config) -> None:
    """ValueError naming the setting unless `prefetch` and `blend` suit a policy of `config`."""
    top = max_prefetch(config)
    if isinstance(prefetch, bool) or not isinstance(prefetch, int) or not 0 <= prefetch <= top:
        raise ValueError(
            f"prefetch must be an integer in [0, {top}] for this policy (horizon {config.horizon}, "
            f"n_obs_steps {config.n_obs_steps}, n_action_steps {config.n_action_steps}); "
            f"got {prefetch!r}"
        )
    if blend not in BLENDS:
        raise ValueError(f"blend must be one of {list(BLENDS)}, got {blend!r}")
