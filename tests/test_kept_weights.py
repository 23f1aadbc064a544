"""The final EMA weights kept in results/ load and predict, with no retraining."""

from pathlib import Path

import pytest
import torch

from moedp.policy import DiffusionPolicy

RESULTS = Path(__file__).resolve().parents[1] / "results"
KEPT = sorted(p.parent for p in RESULTS.glob("*/*/*/seed*/checkpoints/latest/policy/model.safetensors"))


def test_results_keep_weights():
    assert KEPT, f"no kept weights under {RESULTS}"


@pytest.mark.parametrize("folder", KEPT, ids=[str(p.relative_to(RESULTS).parents[2]) for p in KEPT])
def test_kept_weights_load_and_predict_one_chunk(folder):
    policy = DiffusionPolicy.from_pretrained(folder)
    config = policy.config
    g = torch.Generator().manual_seed(0)
    # inside the normaliser's range, so the condition is a state the policy was trained on
    obs = {
        k: (policy.normalizer.unnormalize(k, torch.rand(1, config.n_obs_steps, d, generator=g) * 2 - 1))
        for k, d in config.encoder.lowdim.items()
    }
    height, width = config.encoder.image_size
    for camera in config.encoder.cameras:  # image policies: frames as the env gives them, uint8 RGB
        obs[camera] = torch.randint(
            0, 256, (1, config.n_obs_steps, height, width, 3), generator=g, dtype=torch.uint8
        )
    out = policy.predict_action(obs, generator=g)
    assert out.action.shape == (1, config.n_action_steps, config.action_dim)
    assert torch.isfinite(out.action).all()
    assert all(p.dtype == torch.float32 for p in policy.parameters())  # float16 on disk, float32 in use
