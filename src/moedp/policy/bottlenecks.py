"""The layers a policy can put between encoder and denoiser (z -> z'), by kind.

| kind | `PolicyConfig` field | layer | what it is |
| --- | --- | --- | --- |
| `none` | - | - | z' = z: Diffusion Policy |
| `moe` | `moe` (`MoEConfig`) | `moe.MoE` | the routed Mixture of Experts (MoE-DP) |
| `dense` | `dense` (`DenseMlpConfig`) | `moe.DenseMlp` | one dense MLP d -> hidden -> d (dp_mlp) |

A policy has at most one: the kind is the `PolicyConfig` field that is set. The field names are
also the weights' name prefixes (`moe.`, `dense.`), so checkpoints keep loading. A method
(`moe_dp`, `dp`, `dp_mlp`, ...) is a named setting of one kind: see `moedp.policy.variants`.
Plain data, no torch: PolicyConfig checks against it when the CLI parses arguments.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Bottleneck:
    field: str | None  # the PolicyConfig field holding its settings (None: no layer)
    routed: bool = False  # it has a router: RoutingInfo, RouterOverride, expert analysis and control


BOTTLENECKS: dict[str, Bottleneck] = {
    "none": Bottleneck(field=None),
    "moe": Bottleneck(field="moe", routed=True),
    "dense": Bottleneck(field="dense"),
}
NONE = "none"


def bottleneck_fields() -> tuple[str, ...]:
    """The PolicyConfig fields of every kind with a layer (at most one of them is set)."""
    return tuple(b.field for b in BOTTLENECKS.values() if b.field is not None)


def bottleneck_of(policy_config) -> str:
    """The kind of a PolicyConfig (or of its JSON dict): the one bottleneck field set, else none."""

    def value(name: str):
        return (
            policy_config.get(name) if isinstance(policy_config, dict) else getattr(policy_config, name, None)
        )

    return next(
        (kind for kind, b in BOTTLENECKS.items() if b.field is not None and value(b.field) is not None), NONE
    )
