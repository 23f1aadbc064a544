"""Training DP and MoE-DP: the config and its presets, the trainer, resumable training checkpoints.

    from moedp.training import resolve_config, train
    config = resolve_config("cpu_lowdim", "table_cleanup", "moe_dp", ["optim.lr=3e-4"])
    summary = train(config, "runs/tc_moe")  # train(config, "runs/tc_moe", resume=True) continues it

config.py      TrainConfig (what RUN/config.json holds) and `--set KEY=VALUE` overrides
presets.py     the named presets (cpu_lowdim, paper_image, ...)
resolve.py     resolve_config: preset + set files + overrides, checked; read_set_file
trainer.py     Trainer and train(): data, Accelerate, EMA, periodic evaluation, checkpoints
checkpoint.py  RUN/checkpoints/<name>/ written atomically, read back for --resume
threads.py     how many torch threads a run takes (a number, or "auto": by what the machine has free)

Names are loaded on first use: `resolve_config` does not import torch.
"""

from moedp.lazy_exports import lazy_exports

_MODULE_OF = {
    "TrainConfig": "config",
    "apply_overrides": "config",
    "PRESETS": "presets",
    "make_preset": "presets",
    "read_set_file": "resolve",
    "resolve_config": "resolve",
    "Trainer": "trainer",
    "TrainingError": "trainer",
    "TrainingInterrupted": "trainer",
    "train": "trainer",
}

__all__ = sorted(_MODULE_OF)


__getattr__, __dir__ = lazy_exports(__name__, _MODULE_OF, globals())
