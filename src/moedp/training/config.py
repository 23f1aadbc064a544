"""Training configuration: one typed dataclass tree, resolved from a preset plus `--set`
overrides and saved as `config.json` in the run folder (a resumed run reads it back).
"""

from __future__ import annotations

import dataclasses
import json
import os
import types
import typing
from dataclasses import dataclass, field
from typing import Any

from moedp.evaluation.conditions import ConditionError, check_conditions
from moedp.policy.config import PolicyConfig
from moedp.policy.precision import PrecisionError, check_precision
from moedp.policy.variants import DP, MOE_DP, get_variant

INFER_FROM_DATA = -1  # a low-dim size of -1 in a preset is read from the dataset at start-up


@dataclass
class DataConfig:
    dataset: str | None = None  # hdf5 file or LeRobot v3 folder; default data/<task>.hdf5 (stored absolute)
    # robomimic filter key: train on mask/<filter_key>; "auto": mask/train when the file has it (its
    # mask/valid then gives valid/loss), else every demo; None: every demo
    filter_key: str | None = "auto"
    num_demos: int | None = None  # first N demos (of the filter key's); None: all
    valid_fraction: float = 0.0  # > 0: hold out this fraction of the training demos instead of mask/valid
    key_map: dict[str, str] = field(default_factory=dict)  # policy obs key -> key in the file
    subtask_column: str | None = (
        None  # LeRobot import: per-frame column of subtask labels (None: one subtask)
    )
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
    conditions: str = "both"  # moedp.evaluation.conditions' grammar, e.g. "nominal,disturbed:red_cube"
    workers: int = 2
    sampler: str = "ddpm"
    num_inference_steps: int | None = None  # None: the sampler's default (DDPM 100, DDIM 10)
    max_steps: int | None = None  # cut episodes short (quick checks); None: the task's horizon
    videos: int = (
        1  # mp4s per condition of each evaluation during training (RUN/eval/epoch_NNNN/videos); 0: none
    )


@dataclass
class LogConfig:
    every_steps: int = 50  # metrics.jsonl / TensorBoard scalars
    # `latest` is written every this many steps if checkpoint_min_seconds have passed since the last
    # save, after an evaluation during training, at the end, and on SIGTERM / Ctrl-C
    checkpoint_every_steps: int = 500
    checkpoint_min_seconds: float = 30.0
    tensorboard: bool = True
    wandb: bool = False
    wandb_project: str = "moedp"


@dataclass
class AdaptiveMoEConfig:
    """Adapting the MoE layer inside one run (training/adaptive_moe.py), the cheap alternative to
    `moedp sweep --auto-moe`: start with many experts, prune the ones the router leaves unused,
    and steer beta so that the router's entropy reaches a target. Off by default."""

    every_steps: int = 0  # how often the router is measured (on fixed training windows); 0: off
    prune_share: float = (
        0.0  # prune experts that win fewer than this share of a uniform router's windows; 0: none
    )
    prune_until: float = 0.5  # fraction of the step budget after which the experts stay as they are
    min_experts: int = 0  # never fewer active experts (at least top_k + 1)
    target_entropy: float | None = (
        None  # mean router entropy / ln(active experts) to steer to; None: beta fixed
    )
    entropy_gain: float = 1.0  # beta *= exp(gain * (entropy fraction - target)) at each measurement
    max_entropy_weight: float = 1.0  # beta is kept within [1e-5, this]


@dataclass
class TrainConfig:
    task: str | None = None
    method: str = MOE_DP  # a name in moedp.policy.variants.VARIANTS
    preset: str = "cpu_lowdim"
    seed: int = 0
    threads: int | str | None = (
        None  # torch intra-op threads: a number, "auto" (training/threads.py) or None (torch's default)
    )
    # the networks' arithmetic: fp32, bf16 or auto (bf16 where the hardware has it); config.json of a
    # run holds what was chosen (policy/precision.py)
    precision: str = "fp32"
    ema_power: float = 0.75
    ema_max_decay: float = 0.9999
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    data: DataConfig = field(default_factory=DataConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    log: LogConfig = field(default_factory=LogConfig)
    adaptive: AdaptiveMoEConfig = field(default_factory=AdaptiveMoEConfig)

    def __post_init__(self) -> None:
        get_variant(self.method)  # ConfigError naming the known methods
        if not (self.threads in (None, "auto") or (type(self.threads) is int and self.threads > 0)):
            raise ValueError(f"threads must be a positive number, \"auto\" or null, got {self.threads!r}")
        try:
            check_conditions(self.eval.conditions)
        except ConditionError as err:
            raise ValueError(f"eval.conditions: {err}") from None
        try:
            check_precision(self.precision)
        except PrecisionError as err:
            raise ValueError(str(err)) from None

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def split_demos(self, dataset: str | os.PathLike) -> tuple[list[str], list[str]]:
        """(training, validation) demo names this config takes from the hdf5 file `dataset`
        (data.filter_key, data.num_demos, data.valid_fraction, seed): what the trainer trains on."""
        from moedp.data.dataset import split_demos

        return split_demos(
            dataset, self.data.num_demos, self.data.valid_fraction, self.seed, filter_key=self.data.filter_key
        )

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "TrainConfig":
        data = dict(data)
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown config key(s) {', '.join(unknown)}")
        if isinstance(data.get("data"), dict) and "filter_key" not in data["data"]:
            data["data"] = {
                **data["data"],
                "filter_key": None,
            }  # a run from before filter keys used every demo
        sections = {
            "data": DataConfig,
            "optim": OptimConfig,
            "eval": EvalConfig,
            "log": LogConfig,
            "adaptive": AdaptiveMoEConfig,
        }
        _check_field_types(cls, data, "")  # e.g. optim.lr="fast" in an edited config.json: one line naming it
        if isinstance(data.get("policy"), dict):
            from moedp.policy.config import REQUIRED_CONFIG_KEYS  # checkpoint's, without torch

            missing = [f"policy.{k}" for k in REQUIRED_CONFIG_KEYS if k not in data["policy"]]
            if missing:  # a default would silently train (or resume into) another policy
                raise ValueError(f"config {missing[0]}: missing; a run config gives {', '.join(missing)}")
        for name, section in sections.items():
            if name in data:
                data[name] = _section(section, data[name], name)
        if "policy" in data:
            data["policy"] = PolicyConfig.from_dict(data["policy"])
        return cls(**data)


def _check_field_types(cls: type, values: Any, path: str) -> None:
    """Each value of a config read from JSON against its field's type, nested sections included;
    a ValueError names the first dotted key that does not fit (floats must be finite)."""
    import math

    if not isinstance(values, dict):
        return  # reported by the section's own check
    hints = typing.get_type_hints(cls)
    for key, value in values.items():
        if key not in hints:
            continue  # unknown keys are reported by name when the section is built
        tp, where = hints[key], f"{path}.{key}" if path else key
        if dataclasses.is_dataclass(value) or (value is None and type(None) in typing.get_args(tp)):
            continue  # a section already built, or null where the field may be None
        try:
            _convert(_as_json(value), tp)
        except _Mismatch:
            raise ValueError(f"config {where}: expected {_type_name(tp)}, got {value!r}"[:300]) from None
        if _strip_optional(tp) is float and isinstance(value, float) and not math.isfinite(value):
            raise ValueError(f"config {where}: expected a finite number, got {value!r}")
        section = _dataclass_of(tp)
        if section is not None:
            _check_field_types(section, value, where)


def _as_json(value: Any) -> Any:
    """Tuples as lists, as JSON holds them (a config dict from dataclasses.asdict has tuples)."""
    if isinstance(value, (list, tuple)):
        return [_as_json(v) for v in value]
    if isinstance(value, dict):
        return {k: _as_json(v) for k, v in value.items()}
    return value


def config_differences(a: Any, b: Any, path: str = "") -> list[tuple[str, Any, Any]]:
    """(dotted key, a's value, b's value) wherever two config JSON trees differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        return [
            d
            for k in sorted(set(a) | set(b))
            for d in config_differences(a.get(k), b.get(k), f"{path}.{k}" if path else k)
        ]
    return [] if a == b else [(path, a, b)]


def overridden_values(config: TrainConfig, overrides: list[str]) -> list[str]:
    """ "key: before -> after" for each value `overrides` would change in `config` (a resumed run
    continues as configured, so its callers refuse any); a bad key or value raises as in
    apply_overrides."""
    before = json.loads(config.to_json())  # as config.json holds it (lists, not tuples)
    after = apply_overrides(json.loads(config.to_json()), overrides)
    return [f"{k}: {b!r} -> {a!r}" for k, b, a in config_differences(before, after)]


def _section(cls: type, values: dict[str, Any], path: str) -> Any:
    if not isinstance(values, dict):
        raise ValueError(f"config {path}: expected an object")
    unknown = sorted(set(values) - {f.name for f in dataclasses.fields(cls)})
    if unknown:
        raise ValueError(f"unknown config key(s) {', '.join(f'{path}.{k}' for k in unknown)}")
    values = {k: tuple(v) if isinstance(v, list) and k == "betas" else v for k, v in values.items()}
    return cls(**values)


def apply_overrides(
    config: dict[str, Any], assignments: list[str], schema: type | None = None
) -> dict[str, Any]:
    """Apply `key.sub=value` strings to a config dict, each value parsed against the type of its
    field in `schema` (default TrainConfig): JSON for lists, tuples and dicts, `true`/`false` for
    booleans, numbers for int / float, `null` where the field may be None, anything else as text.
    `data.key_map.object=object-state` sets one entry of a dict field. Errors (ValueError) are one
    line naming the key, the expected type and the value."""
    import typing

    node_type: Any = TrainConfig if schema is None else schema
    for assignment in assignments:
        key, sep, raw = assignment.partition("=")
        if not sep or not key:
            raise ValueError(f"--set {assignment!r}: expected key=value, e.g. optim.lr=3e-4")
        node, field_type = config, node_type
        parts = key.split(".")
        for i, part in enumerate(parts):
            where = ".".join(parts[:i]) or "config"
            if not isinstance(node, dict):
                if part and parts[i - 1] == "moe" and node is None:
                    raise ValueError(
                        f"--set {key}: this policy has no MoE layer (method {config.get('method', DP)})"
                    )
                raise ValueError(f"--set {key}: {where} is not a config section")
            inner = _dataclass_of(field_type)
            if inner is not None:
                hints = typing.get_type_hints(inner)
                if part not in hints:
                    raise ValueError(f"--set {key}: unknown key; {where} has {sorted(node)}")
                field_type = hints[part]
            else:  # an entry of a dict field: dict[str, V]
                args = typing.get_args(_strip_optional(field_type))
                if typing.get_origin(_strip_optional(field_type)) is not dict:
                    raise ValueError(f"--set {key}: {where} is not a config section")
                field_type = args[1] if args else Any
            if i < len(parts) - 1:
                node = node.get(part)
        node[parts[-1]] = parse_value(key, raw, field_type)
    return config


def _strip_optional(tp: Any) -> Any:
    import types
    import typing

    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0]
    return tp


def _dataclass_of(tp: Any) -> type | None:
    tp = _strip_optional(tp)
    return tp if dataclasses.is_dataclass(tp) else None


def _type_name(tp: Any) -> str:
    import typing

    if tp is Any:
        return "any value"
    inner = _strip_optional(tp)
    name = {bool: "true or false", int: "an integer", float: "a number", str: "text"}.get(inner)
    if name is None:
        origin, args = typing.get_origin(inner), typing.get_args(inner)
        if dataclasses.is_dataclass(inner):
            name = "a JSON object (a config section)"
        elif origin is dict:
            name = f"a JSON object {{name: {_type_name(args[1])}}}" if args else "a JSON object"
        elif origin in (tuple, list):
            if origin is tuple and args and args[-1] is not Ellipsis:
                name = f"a JSON list [{', '.join(_type_name(a) for a in args)}]"
            else:
                name = f"a JSON list [{_type_name(args[0])}, ...]" if args else "a JSON list"
        else:
            name = str(inner)
    return name + (" or null" if inner is not tp else "")


class _Mismatch(Exception):
    pass


def parse_value(key: str, raw: str, field_type: Any) -> Any:
    """`raw` (the text after `=`) as a value of `field_type`, or a one-line ValueError."""
    try:
        if _strip_optional(field_type) is not field_type and raw.strip() in ("null", "None", "none"):
            return None
        if _strip_optional(field_type) is str:
            return raw
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            if _strip_optional(field_type) is Any or _union_with_str(_strip_optional(field_type)):
                return raw  # e.g. threads=auto for an `int | str` field
            raise _Mismatch from None
        return _convert(value, field_type)
    except _Mismatch:
        raise ValueError(f"--set {key}: expected {_type_name(field_type)}, got {raw!r}") from None


def _union_with_str(tp: Any) -> bool:
    """A union that takes text, e.g. `int | str` (threads: a number or "auto")."""
    return typing.get_origin(tp) in (typing.Union, types.UnionType) and str in typing.get_args(tp)


def _convert(value: Any, tp: Any) -> Any:
    """A JSON value checked (and converted: lists to tuples, ints to floats) against a field type."""
    import typing

    if tp is Any:
        return value
    inner = _strip_optional(tp)
    if value is None:
        if inner is tp:
            raise _Mismatch
        return None
    origin, args = typing.get_origin(inner), typing.get_args(inner)
    if inner is bool:
        if not isinstance(value, bool):
            raise _Mismatch
        return value
    if inner is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise _Mismatch
        return value
    if inner is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise _Mismatch
        return float(value)
    if inner is str:
        if not isinstance(value, str):
            raise _Mismatch
        return value
    if dataclasses.is_dataclass(inner):
        if not isinstance(value, dict):
            raise _Mismatch
        return value  # checked field by field when the config is built
    if origin is dict:
        if not isinstance(value, dict):
            raise _Mismatch
        return {str(k): _convert(v, args[1] if args else Any) for k, v in value.items()}
    if origin in (tuple, list):
        if not isinstance(value, list):
            raise _Mismatch
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise _Mismatch
            return [_convert(v, a) for v, a in zip(value, args)]
        return [_convert(v, args[0] if args else Any) for v in value]
    return value


__all__ = [
    "AdaptiveMoEConfig",
    "DataConfig",
    "EvalConfig",
    "config_differences",
    "INFER_FROM_DATA",
    "LogConfig",
    "OptimConfig",
    "TrainConfig",
    "apply_overrides",
]
