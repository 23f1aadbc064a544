"""Training configuration: one typed dataclass tree, resolved from a preset plus `--set`
overrides and saved as `config.json` in the run folder (a resumed run reads it back).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import Any

from moedp.policy.config import PolicyConfig

METHODS = ("moe_dp", "dp", "dp_mlp", "dp_mlp_wide")  # presets.bottleneck_for says what each is
INFER_FROM_DATA = -1  # a low-dim size of -1 in a preset is read from the dataset at start-up


@dataclass
class DataConfig:
    dataset: str | None = None  # hdf5 file; default data/<task>.hdf5
    num_demos: int | None = None  # first N demos of the file; None: all
    valid_fraction: float = 0.0  # demos held out for a validation loss
    key_map: dict[str, str] = field(default_factory=dict)  # policy obs key -> key in the file
    num_workers: int = 0  # DataLoader worker processes


@dataclass
class OptimConfig:
    lr: float = 1e-4
    betas: tuple[float, float] = (0.95, 0.999)
    weight_decay: float = 1e-6
    warmup_steps: int = 500
    batch_size: int = 128  # per process
    num_epochs: int = 500
    max_steps: int | None = None  # cut training (and the cosine schedule) at this many steps
    grad_clip_norm: float | None = None


@dataclass
class EvalConfig:
    every_epochs: int = 10  # 0 disables periodic evaluation
    episodes: int = 50  # per condition
    conditions: str = "both"  # nominal | disturbed | both, or a list like "nominal,disturbed:red_cube"
    workers: int = 2
    sampler: str = "ddpm"
    num_inference_steps: int | None = None  # None: the sampler's default (DDPM 100, DDIM 10)
    max_steps: int | None = None  # cut episodes short (quick checks); None: the task's horizon


@dataclass
class LogConfig:
    every_steps: int = 50  # metrics.jsonl / TensorBoard scalars
    checkpoint_every_steps: int = 500  # `latest` is also written at every epoch end
    tensorboard: bool = True
    wandb: bool = False
    wandb_project: str = "moedp"


@dataclass
class TrainConfig:
    task: str | None = None
    method: str = "moe_dp"
    preset: str = "cpu_lowdim"
    seed: int = 0
    threads: int | None = None  # torch intra-op threads; None: torch's default
    ema_power: float = 0.75
    ema_max_decay: float = 0.9999
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    data: DataConfig = field(default_factory=DataConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    log: LogConfig = field(default_factory=LogConfig)

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {self.method!r}")
        for condition in self.eval.conditions.split(","):
            if condition not in ("nominal", "disturbed", "both") and not condition.startswith("disturbed:"):
                raise ValueError(f"eval.conditions: {condition!r} is not nominal, disturbed, both or "
                                 "disturbed:<object> (comma-separated lists allowed)")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "TrainConfig":
        data = dict(data)
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown config key(s) {', '.join(unknown)}")
        sections = {"data": DataConfig, "optim": OptimConfig, "eval": EvalConfig, "log": LogConfig}
        for name, section in sections.items():
            if name in data:
                data[name] = _section(section, data[name], name)
        if "policy" in data:
            data["policy"] = PolicyConfig.from_dict(data["policy"])
        return cls(**data)


def _section(cls: type, values: dict[str, Any], path: str) -> Any:
    if not isinstance(values, dict):
        raise ValueError(f"config {path}: expected an object")
    unknown = sorted(set(values) - {f.name for f in dataclasses.fields(cls)})
    if unknown:
        raise ValueError(f"unknown config key(s) {', '.join(f'{path}.{k}' for k in unknown)}")
    values = {k: tuple(v) if isinstance(v, list) and k == "betas" else v for k, v in values.items()}
    return cls(**values)


def apply_overrides(config: dict[str, Any], assignments: list[str]) -> dict[str, Any]:
    """Apply `key.sub=value` strings (values parsed as JSON, else taken as strings) to a config dict."""
    for assignment in assignments:
        key, sep, raw = assignment.partition("=")
        if not sep or not key:
            raise ValueError(f"--set {assignment!r}: expected key=value, e.g. optim.lr=3e-4")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        node = config
        parts = key.split(".")
        for i, part in enumerate(parts[:-1]):
            if not isinstance(node.get(part), dict):
                if part == "moe" and node.get(part) is None:
                    raise ValueError(f"--set {key}: this policy has no MoE layer (method dp)")
                raise ValueError(f"--set {key}: {'.'.join(parts[:i + 1])} is not a config section")
            node = node[part]
        if parts[-1] not in node:
            raise ValueError(f"--set {key}: unknown key; {'.'.join(parts[:-1]) or 'config'} has {sorted(node)}")
        node[parts[-1]] = value
    return config


__all__ = ["DataConfig", "EvalConfig", "INFER_FROM_DATA", "LogConfig", "METHODS", "OptimConfig", "TrainConfig",
           "apply_overrides"]
