"""Observation encoder: images and low-dim state of one observation step -> feature z_t.

Per camera: ResNet18 (torchvision blocks, trained from scratch, GroupNorm instead of
BatchNorm because EMA and small batches make BatchNorm statistics unreliable), spatial-softmax
keypoints, a linear projection. Random crop in training, centre crop in eval. Low-dim keys are
normalised and concatenated after the camera features, in the order of the config.
"""

from __future__ import annotations

import torch
from torch import nn
from torchvision.models.resnet import BasicBlock

from moedp.policy.config import EncoderConfig
from moedp.policy.normalizer import Normalizer, normalize_image

GROUPNORM_CHANNELS_PER_GROUP = 16


def group_norm(channels: int) -> nn.GroupNorm:
    return nn.GroupNorm(max(1, channels // GROUPNORM_CHANNELS_PER_GROUP), channels)


def resnet18_trunk(width: float = 1.0) -> nn.Sequential:
    """ResNet18 without its pooling/classifier head, from torchvision's BasicBlock.

    width=1.0 is exactly torchvision's resnet18 (11.18M parameters without fc); a smaller
    width scales every stage's channels, for CPU presets.
    """
    stem = max(8, int(round(64 * width)))
    layers: list[nn.Module] = [
        nn.Conv2d(3, stem, kernel_size=7, stride=2, padding=3, bias=False),
        group_norm(stem),
        nn.ReLU(inplace=True),
        nn.MaxPool2d(kernel_size=3, stride=2, padding=1),
    ]
    in_ch = stem
    for stage, base in enumerate((64, 128, 256, 512)):
        out_ch = max(8, int(round(base * width)))
        stride = 1 if stage == 0 else 2
        downsample = None
        if stride != 1 or in_ch != out_ch:
            downsample = nn.Sequential(
                nn.Conv2d(in_ch, out_ch, 1, stride=stride, bias=False), group_norm(out_ch)
            )
        layers.append(BasicBlock(in_ch, out_ch, stride, downsample, norm_layer=group_norm))
        layers.append(BasicBlock(out_ch, out_ch, norm_layer=group_norm))
        in_ch = out_ch
    trunk = nn.Sequential(*layers)
    trunk.out_channels = in_ch
    return trunk


class SpatialSoftmax(nn.Module):
    """Feature map (C, H, W) -> K keypoints (x, y) in [-1, 1], the expected position of each."""

    def __init__(self, in_channels: int, num_keypoints: int, height: int, width: int):
        super().__init__()
        self.to_keypoints = nn.Conv2d(in_channels, num_keypoints, kernel_size=1)
        ys, xs = torch.meshgrid(torch.linspace(-1, 1, height), torch.linspace(-1, 1, width), indexing="ij")
        self.register_buffer("grid", torch.stack([xs.flatten(), ys.flatten()], dim=-1), persistent=False)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        heat = self.to_keypoints(features).flatten(2)  # (B, K, H*W)
        attention = heat.softmax(dim=-1)
        return (attention @ self.grid).flatten(1)  # (B, K*2)


class CameraEncoder(nn.Module):
    def __init__(self, config: EncoderConfig):
        super().__init__()
        self.crop_size = tuple(config.crop_size)
        self.backbone = resnet18_trunk(config.backbone_width)
        with torch.no_grad():
            fmap = self.backbone(torch.zeros(1, 3, *self.crop_size))
        self.keypoints = SpatialSoftmax(
            self.backbone.out_channels, config.num_keypoints, fmap.shape[2], fmap.shape[3]
        )
        self.project = nn.Linear(2 * config.num_keypoints, config.camera_feature_dim)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """images: (B, 3, H, W) as stored (uint8 0..255; any memory layout) -> (B, camera_feature_dim).

        Cropped before normalising (a quarter less to convert) and run channels-last: frames are
        stored height x width x channel, which is channels-last already, and the CPU's convolutions
        (bf16 backward above all) are faster in that layout than in NCHW (docs/cpu_recipe.md)."""
        images = random_crop(images, self.crop_size) if self.training else center_crop(images, self.crop_size)
        # float32 channels-last first, then normalised in place: elementwise ops on the crop's
        # strided view take ~4 ms a camera, on a dense tensor ~0.3 ms
        dense = torch.empty(images.shape, device=images.device, memory_format=torch.channels_last).copy_(
            images
        )
        images = normalize_image(dense, out=dense)
        return self.project(self.keypoints(self.backbone(images)))


def center_crop(images: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    h, w = images.shape[-2:]
    top, left = (h - size[0]) // 2, (w - size[1]) // 2
    return images[..., top : top + size[0], left : left + size[1]]


def random_crop(images: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """An independent random crop per image of (B, C, H, W) (a data augmentation, training only):
    one gather from the view of every crop window, 4-8x faster than indexing pixel by pixel."""
    b, _, h, w = images.shape
    tops = torch.randint(0, h - size[0] + 1, (b,), device=images.device)
    lefts = torch.randint(0, w - size[1] + 1, (b,), device=images.device)
    windows = images.unfold(2, size[0], 1).unfold(3, size[1], 1)  # (B, C, H - h' + 1, W - w' + 1, h', w')
    return windows[torch.arange(b, device=images.device), :, tops, lefts]  # (B, C, h', w')


class ObsEncoder(nn.Module):
    """dict of (B, T, ...) raw observations -> (B, T, feature_dim)."""

    def __init__(self, config: EncoderConfig):
        super().__init__()
        self.config = config
        self.cameras = nn.ModuleDict({name: CameraEncoder(config) for name in config.cameras})
        self.feature_dim = config.feature_dim

    def forward(self, obs: dict[str, torch.Tensor], normalizer: Normalizer) -> torch.Tensor:
        """`normalizer` is the policy's (it owns the statistics; the encoder only uses them)."""
        missing = [k for k in (*self.config.cameras, *self.config.lowdim) if k not in obs]
        if missing:
            raise KeyError(f"observation is missing key(s) {', '.join(missing)}")
        features = []
        for name, encoder in self.cameras.items():
            images = obs[name]  # (B, T, H, W, 3) uint8 as stored, or (B, T, 3, H, W)
            if images.shape[-1] == 3:
                images = images.movedim(-1, -3)
            b, t = images.shape[:2]
            expected = (3, *self.config.image_size)
            if tuple(images.shape[2:]) != expected:
                raise ValueError(
                    f"observation {name!r}: expected images of shape "
                    f"{expected}, got {tuple(images.shape[2:])}"
                )
            feats = encoder(images.reshape(b * t, *images.shape[2:]))
            features.append(feats.view(b, t, -1))
        for key, dim in self.config.lowdim.items():
            x = obs[key].float()
            if x.shape[-1] != dim:
                raise ValueError(f"observation {key!r}: expected last dimension {dim}, got {x.shape[-1]}")
            features.append(normalizer.normalize(key, x))
        return torch.cat(features, dim=-1)
