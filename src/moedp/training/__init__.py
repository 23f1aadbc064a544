"""Training DP and MoE-DP: the config and its presets, the trainer, resumable training checkpoints.

config.py      TrainConfig (what RUN/config.json holds) and `--set KEY=VALUE` overrides
presets.py     the named presets (cpu_lowdim, paper_image, ...)
trainer.py     Trainer: data, Accelerate, EMA, periodic evaluation, checkpoints
checkpoint.py  RUN/checkpoints/<name>/ written atomically, read back for --resume
threads.py     how many torch threads a run takes (a number, or "auto": by what the machine has free)
"""
