"""Typed configuration of a policy: what goes in, what comes out, and every size in between.

A `PolicyConfig` fully determines the network; it is saved as JSON beside the weights, and a
checkpoint is only loaded into the configuration it was trained with.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import Any

from moedp.policy.bottlenecks import bottleneck_fields, bottleneck_of
from moedp.policy.denoisers import DENOISERS

# robosuite's proprioceptive keys (name -> dimension), the default low-dim input.
DEFAULT_LOWDIM: dict[str, int] = {"robot0_eef_pos": 3, "robot0_eef_quat": 4, "robot0_gripper_qpos": 2}
DEFAULT_CAMERAS: tuple[str, ...] = ("agentview_image", "robot0_eye_in_hand_image")
# Keys a policy config must spell out (moedp.policy.checkpoint's REQUIRED_CONFIG_KEYS), here without
# torch so that `moedp train` checks a config before torch loads.
REQUIRED_CONFIG_KEYS = ("action_dim", "horizon", "n_obs_steps", "n_action_steps", "encoder")
LOWDIM_DTYPE, IMAGE_DTYPE = "float32", "uint8"  # an observation's dtypes, as numpy names them


@dataclass(frozen=True)
class ObservationField:
    """One observation the policy reads at every step (PolicyConfig.observation_spec): a low-dim
    vector, float32 of shape (dim,), or a camera image, uint8 of shape (H, W, 3) RGB."""

    shape: tuple[int, ...]
    dtype: str  # LOWDIM_DTYPE or IMAGE_DTYPE

    @property
    def is_image(self) -> bool:
        return self.dtype == IMAGE_DTYPE


@dataclass
class EncoderConfig:
    """Observation encoder: one ResNet18 per camera plus concatenated low-dim keys."""

    cameras: tuple[str, ...] = DEFAULT_CAMERAS  # empty tuple -> low-dim-only policy
    image_size: tuple[int, int] = (84, 84)
    crop_size: tuple[int, int] = (76, 76)  # random crop in training, centre crop in eval
    backbone_width: float = 1.0  # channel multiplier of the ResNet18 (1.0 = torchvision's)
    num_keypoints: int = 32  # spatial-softmax keypoints per camera
    camera_feature_dim: int = 64  # linear projection of the keypoints
    # key -> dimension; features are concatenated in this order, so it is part of the config
    lowdim: dict[str, int] = field(default_factory=lambda: dict(DEFAULT_LOWDIM))

    @property
    def feature_dim(self) -> int:
        """Size of the per-step feature z_t."""
        return len(self.cameras) * self.camera_feature_dim + sum(self.lowdim.values())


@dataclass
class MoEConfig:
    """The MoE layer between encoder and denoiser (paper Sec. III-B)."""

    num_experts: int = 16
    top_k: int = 2
    expert_hidden_dim: int | None = None  # None -> 2 x feature dim
    router: str = "linear"  # "linear": g = softmax(W_g z) as in the paper; "mlp": one hidden layer
    renormalize: bool = False  # rescale the top-k weights to sum to 1 (official code); paper: no
    load_balance_fraction: str = "argmax"  # f_i from argmax (paper) or "topk" assignments (official code)
    load_balance_weight: float = 0.1  # lambda
    entropy_weight: float = 0.01  # beta
    activation: str = "mish"  # inside each expert MLP: "mish" (as DP's nets) or "silu" (cheaper on CPU)


@dataclass
class DenseMlpConfig:
    """A dense MLP d -> hidden -> d in the MoE layer's place: the `dp_mlp` baseline, which asks
    whether MoE-DP's gain is routing or just one more learned layer between encoder and denoiser.
    hidden_factor = 2 x top_k matches the compute of a top-k MoE whose experts are d -> 2d -> d;
    2 x num_experts comes within ~2 % of the whole MoE layer's parameters."""

    hidden_factor: int = 4  # hidden width = factor x feature dim
    activation: str = "mish"


@dataclass
class UnetConfig:
    """ConditionalUnet1D (Diffusion Policy's settings; its image configs use a step embedding
    of 128, the class default there is 256)."""

    down_dims: tuple[int, ...] = (512, 1024, 2048)
    kernel_size: int = 5
    n_groups: int = 8
    step_embed_dim: int = 128


@dataclass
class MlpDenoiserConfig:
    """MlpDenoiser (a deviation from DP, for CPU-scale low-dim training)."""

    hidden_dim: int = 512
    num_blocks: int = 4
    step_embed_dim: int = 128
    activation: str = "mish"  # "mish" (as DP's UNet) or "silu": 4.5x cheaper fwd+bwd on CPU


@dataclass
class DiffusionConfig:
    num_train_timesteps: int = 100
    beta_schedule: str = "squaredcos_cap_v2"
    clip_sample: bool = True
    sampler: str = "ddpm"  # "ddpm" or "ddim"
    num_inference_steps: int | None = None  # None: all training steps for DDPM, 10 for DDIM


@dataclass
class PolicyConfig:
    action_dim: int = 7
    horizon: int = 16  # H: predicted actions
    n_obs_steps: int = 2  # To: observation steps conditioning one prediction
    n_action_steps: int = 8  # Ta: actions executed per prediction
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    moe: MoEConfig | None = field(default_factory=MoEConfig)  # None -> plain Diffusion Policy
    dense: DenseMlpConfig | None = None  # the dp_mlp baseline's dense layer (only without moe)
    denoiser: str = (
        "unet"  # a name in moedp.policy.denoisers.DENOISERS: "unet" (DP's), "mlp" (config in `mlp`)
    )
    unet: UnetConfig = field(default_factory=UnetConfig)
    mlp: MlpDenoiserConfig = field(default_factory=MlpDenoiserConfig)
    diffusion: DiffusionConfig = field(default_factory=DiffusionConfig)

    def __post_init__(self) -> None:
        if self.n_action_steps < 1 or self.action_dim == 0 or self.action_dim < -1:  # -1: read from the data
            raise ValueError(
                f"n_action_steps and action_dim must be >= 1, got {self.n_action_steps} and {self.action_dim}"
            )
        if self.n_obs_steps < 1 or self.horizon < self.n_obs_steps - 1 + self.n_action_steps:
            raise ValueError(
                f"horizon ({self.horizon}) must cover n_obs_steps-1 + n_action_steps "
                f"({self.n_obs_steps - 1} + {self.n_action_steps})"
            )
        if self.moe is not None and not 1 <= self.moe.top_k <= self.moe.num_experts:
            raise ValueError(
                f"moe.top_k must be in [1, num_experts={self.moe.num_experts}], got {self.moe.top_k}"
            )
        layers = [name for name in bottleneck_fields() if getattr(self, name) is not None]
        if len(layers) > 1:
            raise ValueError(f"{' and '.join(layers)} are alternatives: set at most one of them")
        if self.dense is not None and self.dense.hidden_factor < 1:
            raise ValueError(f"dense.hidden_factor must be >= 1, got {self.dense.hidden_factor}")
        if self.denoiser not in DENOISERS:
            raise ValueError(f"denoiser must be one of {', '.join(DENOISERS)}, got {self.denoiser!r}")
        if self.diffusion.sampler not in ("ddpm", "ddim"):
            raise ValueError(f"diffusion.sampler must be 'ddpm' or 'ddim', got {self.diffusion.sampler!r}")
        if self.moe is not None and self.moe.router not in ("linear", "mlp"):
            raise ValueError(f"moe.router must be 'linear' or 'mlp', got {self.moe.router!r}")
        if self.moe is not None and self.moe.load_balance_fraction not in ("argmax", "topk"):
            raise ValueError(
                "moe.load_balance_fraction must be 'argmax' or "
                f"'topk', got {self.moe.load_balance_fraction!r}"
            )

    @property
    def is_moe(self) -> bool:
        return self.moe is not None

    def observation_spec(self) -> dict[str, ObservationField]:
        """Every observation key the policy expects at one step and its shape and dtype: the
        low-dim keys in their concatenation order, then the cameras. A step's observation that
        does not match it cannot be encoded (what evaluation and the server check)."""
        encoder = self.encoder
        spec = {key: ObservationField((int(dim),), LOWDIM_DTYPE) for key, dim in encoder.lowdim.items()}
        height, width = encoder.image_size
        return spec | {
            camera: ObservationField((int(height), int(width), 3), IMAGE_DTYPE) for camera in encoder.cameras
        }

    @property
    def bottleneck(self) -> str:
        """The kind of layer between encoder and denoiser (moedp.policy.bottlenecks): none, moe, dense."""
        return bottleneck_of(self)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)  # key order matters (encoder.lowdim)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "PolicyConfig":
        return _from_dict(cls, data, path="")


def _from_dict(cls: type, data: Any, path: str) -> Any:
    """Build dataclass `cls` from a JSON dict, rejecting unknown keys by their dotted path."""
    if not isinstance(data, dict):
        raise ValueError(f"config{path or ''}: expected an object, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ValueError(f"unknown config key(s) {', '.join(path + '.' + k if path else k for k in unknown)}")
    nested = {
        "encoder": EncoderConfig,
        "moe": MoEConfig,
        "dense": DenseMlpConfig,
        "unet": UnetConfig,
        "mlp": MlpDenoiserConfig,
        "diffusion": DiffusionConfig,
    }
    kwargs = {}
    for name, value in data.items():
        if cls is PolicyConfig and name in nested and value is not None:
            value = _from_dict(nested[name], value, f"{path}.{name}" if path else name)
        elif name in ("cameras", "image_size", "crop_size", "down_dims") and isinstance(value, list):
            value = tuple(value)
        kwargs[name] = value
    return cls(**kwargs)
