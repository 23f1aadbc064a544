"""The policy variants (methods) moedp trains and compares: each a named setting of the layer
between encoder and denoiser (`moedp.policy.bottlenecks`). The one place their names live:
`moedp train --policy`, the presets, the trainer, `moedp sweep --methods`, the report's
columns and figures, the demo's and model cards' labels all read VARIANTS.

| name | label | bottleneck | its settings, from the task's MoE settings (paper Table 2) |
| --- | --- | --- | --- |
| `moe_dp` | MoE-DP | moe | the task's MoE layer |
| `dp` | DP | none | - |
| `dp_mlp` | DP-MLP | dense | hidden = top_k x the experts' 2d: the MoE's active compute |
| `dp_mlp_wide` | DP-MLP-wide | dense | hidden = num_experts x 2d: about the MoE layer's parameters |

A new variant is one entry here (docs/architecture.md, "How to extend"); tests/test_variants.py
adds one and trains, sweeps and reports it. No torch: the CLI reads this for its --help.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from moedp.policy.bottlenecks import BOTTLENECKS, bottleneck_fields, bottleneck_of
from moedp.policy.config import DenseMlpConfig, MoEConfig


@dataclass(frozen=True)
class Variant:
    name: str  # `--policy` / `--methods` name, config.json's "method", a sweep's run folder name
    label: str  # in tables, figures, the demo and model cards
    bottleneck: str  # a name in moedp.policy.bottlenecks.BOTTLENECKS
    # the bottleneck's config (MoEConfig, DenseMlpConfig, ...) from the task's MoEConfig, whose
    # activation is the preset's; None for the `none` bottleneck
    settings: Callable[[MoEConfig], Any] = lambda moe: None
    help: str = ""  # what it is, for `moedp train --help`
    colour: str = "#555555"  # in the report's figures
    # the report's headline table gets a row scope of its own over the tasks this variant ran on
    # (for a baseline run on a few tasks only)
    own_headline_scope: bool = False

    @property
    def routed(self) -> bool:
        """It has a router: expert analysis, control and the auxiliary-loss ablation apply."""
        return BOTTLENECKS[self.bottleneck].routed

    def policy_fields(self, moe: MoEConfig) -> dict[str, Any]:
        """PolicyConfig's bottleneck fields for this variant: its own set, every other one None."""
        fields = dict.fromkeys(bottleneck_fields())
        own = BOTTLENECKS[self.bottleneck].field
        if own is not None:
            fields[own] = self.settings(moe)
        return fields

    def keep_own_bottleneck(self, policy_config) -> None:
        """Clear the other kinds' fields of a PolicyConfig (a config must not carry, e.g., the
        default MoE layer into a DP run)."""
        own = BOTTLENECKS[self.bottleneck].field
        for name in bottleneck_fields():
            if name != own:
                setattr(policy_config, name, None)


MOE_DP, DP = "moe_dp", "dp"  # the paper's two methods: the report's reference columns

VARIANTS: dict[str, Variant] = {
    v.name: v
    for v in (
        Variant(
            MOE_DP,
            "MoE-DP",
            "moe",
            settings=lambda moe: moe,
            help="the task's MoE layer (default)",
            colour="#d95f02",
        ),
        Variant(
            DP, "DP", "none", help="Diffusion Policy, nothing between encoder and denoiser", colour="#8c8c8c"
        ),
        Variant(
            "dp_mlp",
            "DP-MLP",
            "dense",
            colour="#4d4d4d",
            settings=lambda moe: DenseMlpConfig(hidden_factor=2 * moe.top_k, activation=moe.activation),
            help="DP with a dense MLP of MoE-DP's active compute",
        ),
        Variant(
            "dp_mlp_wide",
            "DP-MLP-wide",
            "dense",
            colour="#1f78b4",
            own_headline_scope=True,
            settings=lambda moe: DenseMlpConfig(hidden_factor=2 * moe.num_experts, activation=moe.activation),
            help="DP with a dense MLP of about MoE-DP's total parameters",
        ),
    )
}

# `moedp sweep --methods` names for MoE-DP with auxiliary losses switched off (the paper's
# Table V): name -> (the variant it trains, its --set values, what it leaves out). Its
# config.json says moe_dp; the report tells them apart by the loss weights. moe_dp itself is "LE".
ABLATIONS: dict[str, tuple[str, list[str], str]] = {
    "moe_dp_L": (MOE_DP, ["policy.moe.entropy_weight=0"], "no entropy"),
    "moe_dp_E": (MOE_DP, ["policy.moe.load_balance_weight=0"], "no load balance"),
    "moe_dp_N": (MOE_DP, ["policy.moe.load_balance_weight=0", "policy.moe.entropy_weight=0"], "neither"),
}


def get_variant(name: str) -> Variant:
    """The variant called `name`; a ValueError (ConfigError) naming the known ones otherwise."""
    if name not in VARIANTS:
        from moedp.errors import ConfigError

        raise ConfigError(f"method must be one of {tuple(VARIANTS)}, got {name!r}")
    return VARIANTS[name]


def variants_help() -> str:
    """`name: what it is; ...` for an option's --help."""
    return "; ".join(f"{v.name}: {v.help}" if v.help else v.name for v in VARIANTS.values())


def label_of_policy(policy_config) -> str:
    """A label for a policy folder that names no method: the first variant of its bottleneck."""
    kind = bottleneck_of(policy_config)
    return next(v.label for v in VARIANTS.values() if v.bottleneck == kind)


def label_of(name: str) -> str:
    return VARIANTS[name].label if name in VARIANTS else name


__all__ = [
    "ABLATIONS",
    "DP",
    "MOE_DP",
    "VARIANTS",
    "Variant",
    "get_variant",
    "label_of",
    "label_of_policy",
    "variants_help",
]
