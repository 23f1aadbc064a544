"""Encoder pieces and EMA."""

import torch
import torchvision

from moedp.policy import EMA
from moedp.policy.encoder import center_crop, random_crop, resnet18_trunk


def test_full_width_trunk_is_torchvision_resnet18_without_head_and_without_batchnorm():
    ref = torchvision.models.resnet18(weights=None)
    ref_count = sum(p.numel() for n, p in ref.named_parameters() if not n.startswith("fc."))
    trunk = resnet18_trunk(1.0)
    assert sum(p.numel() for p in trunk.parameters()) == ref_count
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in trunk.modules())
    assert any(isinstance(m, torch.nn.GroupNorm) for m in trunk.modules())
    assert sum(p.numel() for p in resnet18_trunk(0.25).parameters()) < ref_count / 10


def test_crops():
    images = torch.arange(2 * 3 * 84 * 84, dtype=torch.float32).view(2, 3, 84, 84)
    c = center_crop(images, (76, 76))
    torch.testing.assert_close(c, images[..., 4:80, 4:80])
    torch.manual_seed(0)
    r = random_crop(images, (76, 76))
    assert r.shape == (2, 3, 76, 76)
    for b in range(2):  # each crop is a contiguous window of its own image, all channels aligned
        top = int((r[b, 0, 0, 0] - images[b, 0, 0, 0]) // 84)
        left = int((r[b, 0, 0, 0] - images[b, 0, 0, 0]) % 84)
        torch.testing.assert_close(r[b], images[b, :, top : top + 76, left : left + 76])


def test_ema_schedule_and_update():
    model = torch.nn.Linear(2, 2)
    ema = EMA(model)
    assert ema.decay(0) == 0.0  # first update copies the model
    assert 0.9 < ema.decay(1000) < 0.9999 and ema.decay(10**9) == 0.9999
    with torch.no_grad():
        model.weight.fill_(1.0)
    ema.update(model)
    torch.testing.assert_close(ema.model.weight, model.weight)
    with torch.no_grad():
        model.weight.fill_(3.0)
    ema.update(model)  # decay(1) = 1 - 2**-0.75
    d = 1 - 2**-0.75
    torch.testing.assert_close(ema.model.weight, torch.full((2, 2), d * 1.0 + (1 - d) * 3.0))


def test_ema_follows_a_model_whose_tensors_were_replaced():
    model = torch.nn.Sequential(torch.nn.Linear(2, 2), torch.nn.BatchNorm1d(2))
    ema = EMA(model)
    ema.update(model)  # decay 0: a copy
    before = model[0].weight.detach().clone()
    with torch.no_grad():  # what Module.to() does: new storage behind the same Parameter / buffer
        model[0].weight.data = torch.full((2, 2), 5.0)
        model[1].running_mean.data = torch.full((2,), 7.0)
    ema.update(model)
    d = ema.decay(1)
    torch.testing.assert_close(ema.model[0].weight, d * before + (1 - d) * 5.0)
    assert torch.all(ema.model[1].running_mean == 7.0)
