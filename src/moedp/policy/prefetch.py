"""The settings of asynchronous inference (moedp.policy.runner), torch-free so that commands
can check them before anything loads."""

from __future__ import annotations

BLENDS = ("replace", "crossfade")
BLEND_HELP = (
    "how a chunk that arrives while the last one still has actions queued takes over: replace "
    "(the new chunk's actions from this step on) or crossfade (a linear ramp from the queued "
    "actions to the new ones over the steps both cover)"
)


def max_prefetch(config) -> int:
    """The largest `prefetch` a policy allows: a chunk holds horizon - n_obs_steps + 1 actions
    from its newest observation's step on; prefetching uses n_action_steps + prefetch + 1."""
    return config.horizon - config.n_obs_steps - config.n_action_steps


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
