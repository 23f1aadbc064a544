"""Training (`moedp train`): fit DP or MoE-DP on demonstrations, with periodic nominal/disturbed
evaluation.

    moedp train --task table_cleanup --policy moe_dp --preset cpu_lowdim --out runs/tc_moe \\
        [--seed S] [--set k=v]
    moedp train --resume runs/tc_moe
    accelerate launch -m moedp train ...      (one process per device; rank 0 writes files)

Run folder: config.json (resolved), metrics.jsonl, summary.json, tb/ (TensorBoard),
checkpoints/{latest,best}/ (see training/checkpoint.py), eval/ (the layout: moedp.run_folder).

Every step reseeds torch from (seed, rank, step), so a resumed run draws exactly the noise,
diffusion steps and crops the uninterrupted run would have drawn; the batch order is a
permutation seeded by (seed, epoch), resumed at the batch where the checkpoint stopped.
"""

from __future__ import annotations

import contextlib
import json
import math
import signal
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from accelerate import Accelerator, DistributedDataParallelKwargs

from moedp.atomic import remove_stale_tmp, write_text_atomic
from moedp.data.dataset import SequenceDataset, action_dim_of, load_episodes, resolve_lowdim
from moedp.data.lerobot import convert, is_lerobot_folder, policy_features
from moedp.errors import ConfigError, DataError, MoedpError, RunFolderError
from moedp.evaluation.loop import EvalError, conditions_for, evaluate
from moedp.policy import EMA, DiffusionPolicy
from moedp.policy.migration import stack_per_expert_optimizer_state
from moedp.policy.precision import AUTO as AUTO_PRECISION
from moedp.policy.precision import apply_precision, resolve_precision
from moedp.policy.variants import get_variant
from moedp.progress import progress_bar, progress_write
from moedp.run_folder import BEST, LATEST, RunFolder
from moedp.training.adaptive_moe import AdaptiveMoE
from moedp.training.checkpoint import (
    find_checkpoint,
    incomplete_checkpoint_error,
    is_complete,
    load_training_checkpoint,
    recover_checkpoint,
    save_training_checkpoint,
    unfit_checkpoint_error,
)
from moedp.training.config import INFER_FROM_DATA
from moedp.training.threads import AUTO, ThreadChoice, available_cores

DEFAULT_DATA_DIR = Path("data")


def lr_at(step: int, base_lr: float, warmup: int, total: int) -> float:
    """Linear warm-up, then cosine decay to 0 at `total` (diffusers' cosine schedule)."""
    if step < warmup:
        return base_lr * step / max(1, warmup)
    progress = (step - warmup) / max(1, total - warmup)
    return base_lr * 0.5 * (1.0 + math.cos(math.pi * min(1.0, progress)))


LEROBOT_IMPORT_FILE = "dataset.hdf5"


def _import_lerobot(folder: Path, out: Path, config, accelerator, reuse: bool, note_prefix: str = "") -> Path:
    """--dataset DIR holding meta/info.json: a LeRobot v3 dataset, written as our hdf5 to `out`
    (the features the policy uses; cameras resized to its image size) by the main process; a resumed
    run reuses it. Keys, sizes and the subtask column are checked before converting."""
    encoder = config.policy.encoder
    cameras, lowdim = policy_features(
        folder,
        encoder.lowdim,
        encoder.cameras,
        config.data.key_map,
        config.policy.action_dim,
        config.data.subtask_column,
    )
    if accelerator.is_main_process and not (reuse and out.is_file()):
        print(f"{note_prefix}importing LeRobot dataset {folder} into {out}")
        convert(
            folder,
            out,
            image_size=tuple(encoder.image_size),
            cameras=cameras,
            lowdim=lowdim,
            subtask_column=config.data.subtask_column,
            progress=True,
        )
    accelerator.wait_for_everyone()
    return out


THREAD_CHECK_STEPS = 200  # threads=auto looks at the other processes' CPU use this often (~5-10 s)


class TrainingError(MoedpError, RuntimeError):
    """Training that started and cannot go on (a non-finite loss); nothing of the failed step is saved."""


class TrainingInterrupted(Exception):
    """SIGTERM or Ctrl-C stopped training after a step; `latest` holds that step (resume continues it)."""

    def __init__(self, signal_number: int, step: int):
        super().__init__(f"stopped by {signal.Signals(signal_number).name} after step {step}")
        self.signal_number, self.step = signal_number, step


def train(
    config, run_dir: str | Path, resume: bool = False, until_step: int | None = None, note_prefix: str = ""
) -> dict[str, Any] | None:
    """Train `config` (a TrainConfig, e.g. from `resolve_config`) into the run folder `run_dir`, or
    with `resume` continue the run there from its last checkpoint; stop after `until_step` steps in
    total (None: the config's budget). Returns summary.json's contents on the main process (None
    on the other ranks of `accelerate launch`). What `moedp train` runs.

    Raises a MoedpError (ConfigError, DataError, CheckpointError, TrainingError) with a one-line
    message before or during training; a new run folder whose start failed is removed, and a
    folder that already holds a run is refused unless `resume`. On SIGTERM or Ctrl-C it raises
    TrainingInterrupted after saving `latest` (resume continues from it). Its notes (threads,
    precision, demos, recovered files) go to stdout, or stderr beside a progress bar, each line
    starting with `note_prefix` (`moedp train` gives its name)."""
    import shutil

    run_dir = Path(run_dir)
    if not resume and RunFolder(run_dir).config_path.exists():
        raise RunFolderError(f"{run_dir} already holds a run; continue it with resume=True")
    fresh = not resume and not run_dir.exists()
    try:
        trainer = Trainer(config, run_dir, resume=resume, note_prefix=note_prefix)
    except BaseException:  # a failed start leaves no run folder behind (it would block a new start)
        if fresh:
            shutil.rmtree(run_dir, ignore_errors=True)
        raise
    summary = trainer.fit(until_step=until_step)
    return summary if trainer.is_main else None


def step_seed(seed: int, rank: int, step: int) -> int:
    return int(np.random.SeedSequence([seed, rank, step]).generate_state(1)[0])


class Trainer:
    def __init__(self, config, run_dir: str | Path, resume: bool = False, note_prefix: str = ""):
        self.config, self.run_dir = config, Path(run_dir)
        self.note_prefix = note_prefix  # what starts each line the trainer prints
        self.run = RunFolder(self.run_dir)
        self.thread_choice = ThreadChoice(config.threads)
        if self.thread_choice.start():
            torch.set_num_threads(self.thread_choice.threads)
        if config.threads == AUTO:
            print(
                f"{note_prefix}threads=auto: {self.thread_choice.threads} thread(s) ({available_cores()} "
                "cores, "
                f"{'otherwise idle' if self.thread_choice.threads > 1 else 'in use by other processes'})"
            )
        # find_unused_parameters: DDP must not wait for a parameter a config leaves out of the loss
        # (MoE experts are always in the graph: an unselected one gets a zero gradient)
        # cpu=True on a machine without CUDA lets torchrun-launched processes use gloo (MULTI_CPU)
        self.accelerator = Accelerator(
            cpu=not torch.cuda.is_available(),
            kwargs_handlers=[DistributedDataParallelKwargs(find_unused_parameters=True)],
        )
        self.is_main = self.accelerator.is_main_process
        self.device = self.accelerator.device
        precision, note = resolve_precision(config.precision, self.device)
        if self.is_main and note != f"precision={precision}":  # say what auto chose, or why bf16 may be slow
            print(f"{note_prefix}{note}")
        config.precision = precision  # config.json records the arithmetic the run uses
        if resume:  # what a kill left behind: first finish an interrupted publication, then clean up
            if self.is_main:
                for note in recover_checkpoint(self.run.checkpoints, LATEST) + recover_checkpoint(
                    self.run.checkpoints, BEST
                ):
                    print(f"{note_prefix}{note}")
                for stale in remove_stale_tmp(self.run_dir) + remove_stale_tmp(
                    self.run.checkpoints, keep=is_complete
                ):
                    print(f"{note_prefix}removed {stale} (left by a process killed mid-write)")
            self.accelerator.wait_for_everyone()  # every rank reads the checkpoint recovered above

        dataset_path = (
            Path(config.data.dataset or DEFAULT_DATA_DIR / f"{config.task}.hdf5").expanduser().absolute()
        )
        if is_lerobot_folder(dataset_path):  # converted once into the run folder, then trained from there
            dataset_path = _import_lerobot(
                dataset_path,
                self.run_dir.absolute() / LEROBOT_IMPORT_FILE,
                config,
                self.accelerator,
                reuse=resume,
                note_prefix=note_prefix,
            )
        elif config.data.subtask_column and not resume:
            raise ConfigError(
                f"data.subtask_column names a column of a LeRobot dataset; {dataset_path} "
                "is not one (hdf5 files carry per-demo 'subtask' labels or MimicGen term signals)"
            )
        if dataset_path.is_dir():
            raise DataError(
                f"dataset {dataset_path} is a folder without meta/info.json; expected an "
                "hdf5 file or a LeRobot v3 dataset folder"
            )
        if not dataset_path.is_file():
            hint = (
                f"; make it with: moedp collect --task {config.task} --out {dataset_path}"
                if config.task
                else ""
            )
            raise DataError(f"dataset {dataset_path} not found{hint}")
        config.data.dataset = str(dataset_path)
        encoder = config.policy.encoder
        encoder.lowdim = resolve_lowdim(
            dataset_path, encoder.lowdim, config.data.key_map, INFER_FROM_DATA, cameras=encoder.cameras
        )
        if config.policy.action_dim == INFER_FROM_DATA:
            config.policy.action_dim = action_dim_of(dataset_path)
        get_variant(config.method).keep_own_bottleneck(config.policy)  # e.g. no default MoE layer in a DP run
        if config.task is not None and config.eval.every_epochs:
            try:  # fail now, not after the first epochs of training
                conditions_for(config.task, config.eval.conditions)
            except EvalError as e:
                raise ConfigError(f"eval.conditions: {e}") from None
        train_demos, valid_demos = config.split_demos(dataset_path)
        if self.is_main and not resume:
            print(
                f"{note_prefix}{len(train_demos)} training demos"
                + (f", {len(valid_demos)} for valid/loss" if valid_demos else "")
                + (
                    f" (data.filter_key {config.data.filter_key}, "
                    f"data.valid_fraction {config.data.valid_fraction})"
                )
            )
        load = dict(
            lowdim=encoder.lowdim,
            cameras=encoder.cameras,
            image_size=tuple(encoder.image_size),
            action_dim=config.policy.action_dim,
            key_map=config.data.key_map,
        )
        p = config.policy
        self.train_set = SequenceDataset(
            load_episodes(dataset_path, demos=train_demos, **load), p.horizon, p.n_obs_steps, p.n_action_steps
        )
        self.valid_set = (
            SequenceDataset(
                load_episodes(dataset_path, demos=valid_demos, **load),
                p.horizon,
                p.n_obs_steps,
                p.n_action_steps,
            )
            if valid_demos
            else None
        )
        for data in (self.train_set, self.valid_set):
            if data is not None:
                _check_finite_episodes(data.episodes, dataset_path)

        world = self.accelerator.num_processes
        self.steps_per_epoch = len(self.train_set) // config.optim.batch_size // world
        if self.steps_per_epoch == 0:
            raise ConfigError(
                f"{len(self.train_set)} windows cannot fill one batch of "
                f"{config.optim.batch_size} per process; lower optim.batch_size"
            )
        self.total_steps = config.optim.num_epochs * self.steps_per_epoch
        if config.optim.max_steps:
            self.total_steps = min(self.total_steps, config.optim.max_steps)

        torch.manual_seed(config.seed)  # identical initial weights on every rank
        policy = DiffusionPolicy(config.policy).set_precision(config.precision)  # the EMA copy inherits it
        policy.fit_normalizer(self.train_set.normalizer_stats())
        optimizer = torch.optim.AdamW(
            policy.parameters(),
            lr=config.optim.lr,
            betas=tuple(config.optim.betas),
            weight_decay=config.optim.weight_decay,
            fused=True,
        )  # one kernel for all tensors: ~15% of a small CPU step
        self.step = self.epoch = self.batch_in_epoch = 0
        self.history: list[dict[str, Any]] = []
        self.log_window: list[dict[str, float]] = []  # steps since the last log line (kept across a resume)
        self.best_score = -1.0
        self._last_saved: tuple | None = None  # (name, step, epoch, batch) of the last checkpoint written
        self._last_save_time = time.monotonic()  # the floor between step-interval saves counts from here
        self._stop_signal: int | None = None  # SIGTERM / SIGINT received: save and stop after this step
        self.wall_time = self.wall_seconds = 0.0
        try:
            self.adaptive = AdaptiveMoE(config.adaptive, self.total_steps, self.train_set, policy)
        except ValueError as err:
            raise ConfigError(str(err)) from None
        ema_state = None
        checkpoint = find_checkpoint(self.run.checkpoints) if resume else None
        if resume and checkpoint is None:
            if (damaged := incomplete_checkpoint_error(self.run.checkpoints)) is not None:
                raise damaged
            if self.is_main:
                print(f"{self.note_prefix}no checkpoint in {self.run.checkpoints} yet; starting from step 0")
        if checkpoint is not None:
            model_state, optim_state, state = load_training_checkpoint(checkpoint)
            try:  # e.g. config.json's policy edited after the run started: one line, no traceback
                policy.load_state_dict(model_state)
                optimizer.load_state_dict(
                    stack_per_expert_optimizer_state(optim_state, policy)
                )  # runs begun before stacking
                if "adaptive" in state:
                    self.adaptive.load_state_dict(state["adaptive"], policy)
            except (RuntimeError, ValueError, KeyError, TypeError) as err:
                raise unfit_checkpoint_error(checkpoint, self.run.config_path, err) from None
            self.step, self.epoch, self.batch_in_epoch = (
                state["step"],
                state["epoch"],
                state["batch_in_epoch"],
            )
            self.history, self.best_score, self.wall_time = (
                state["history"],
                state["best_score"],
                state["wall_time"],
            )
            self.log_window = state.get("log_window", [])
            self.wall_seconds = self.wall_time
            ema_state = (
                state["ema_step"],
                DiffusionPolicy.from_pretrained(checkpoint / "policy").state_dict(),
            )
        policy.to(self.device)
        self.ema = EMA(policy, power=config.ema_power, max_decay=config.ema_max_decay)
        if ema_state is not None:
            self.ema.load_state_dict({"step": ema_state[0], "model": ema_state[1]})
        self.model, self.optimizer = self.accelerator.prepare(policy, optimizer)

        if self.is_main:
            self.run_dir.mkdir(parents=True, exist_ok=True)
        # on resume TensorBoard hides the events the killed process logged after the checkpoint
        self.logger = _Logger(
            self.run_dir, config, enabled=self.is_main, purge_step=self.step if resume else None
        )
        if self.is_main:  # last: a start that failed (e.g. W&B) leaves no config.json to block --out
            write_text_atomic(self.run.config_path, config.to_json() + "\n")
            self._trim_metrics()

    # -- the loop ----------------------------------------------------------------------------------
    def fit(self, until_step: int | None = None) -> dict[str, Any]:
        stop = self.total_steps if until_step is None else min(until_step, self.total_steps)
        bar = progress_bar(
            total=self.total_steps, initial=self.step, desc="train", unit="step", disable=not self.is_main
        )
        rank = self.accelerator.process_index
        started = last_log = time.perf_counter()
        window = self.log_window
        with self._stop_on_signals():
            self._loop(stop, bar, rank, started, last_log, window)
        bar.close()
        self._save(LATEST, started)
        if self._stop_signal is not None:
            raise TrainingInterrupted(self._stop_signal, self.step)
        self._check_replicas()
        return self._summary()

    def _loop(self, stop: int, bar, rank: int, started: float, last_log: float, window: list) -> None:
        cfg = self.config
        while self.step < stop and self._stop_signal is None:
            loader = self._loader(self.epoch, self.batch_in_epoch)
            self.model.train()
            for batch in loader:
                torch.manual_seed(step_seed(cfg.seed, rank, self.step))
                batch = _to_device(batch, self.device)
                lr = lr_at(self.step, cfg.optim.lr, cfg.optim.warmup_steps, self.total_steps)
                for group in self.optimizer.param_groups:
                    group["lr"] = lr
                loss, logs = self.model(batch)
                if not math.isfinite(logs["loss"]):  # stop before it reaches the weights or a checkpoint
                    raise TrainingError(
                        f"non-finite loss ({logs}) at step {self.step + 1} (epoch "
                        f"{self.epoch}, batch {self.batch_in_epoch}); the batch's windows come from "
                        f"demos {self._batch_demos(self.epoch, self.batch_in_epoch)} of "
                        f"{cfg.data.dataset}; nothing was saved for this step"
                    )
                self.accelerator.backward(loss)
                if cfg.optim.grad_clip_norm:
                    self.accelerator.clip_grad_norm_(self.model.parameters(), cfg.optim.grad_clip_norm)
                self.optimizer.step()
                self.optimizer.zero_grad(set_to_none=True)
                self.ema.update(self.accelerator.unwrap_model(self.model))
                self.step += 1
                if self.adaptive.enabled:
                    self._adapt()
                self.batch_in_epoch += 1
                window.append(logs)
                bar.update(1)
                bar.set_postfix(loss=f"{logs['loss']:.4f}", epoch=self.epoch, refresh=False)
                if self.step % THREAD_CHECK_STEPS == 0 and self.thread_choice.check():
                    torch.set_num_threads(1)
                    progress_write(
                        f"{self.note_prefix}threads=auto: other processes use a core; "
                        f"1 thread from step {self.step} on"
                    )
                if self.step % cfg.log.every_steps == 0:
                    now = time.perf_counter()
                    samples = len(window) * cfg.optim.batch_size * self.accelerator.num_processes
                    keys = [
                        k for k in window[-1] if all(k in w for w in window)
                    ]  # a resumed window may predate a key
                    means = {f"train/{k}": sum(w[k] for w in window) / len(window) for k in keys}
                    extra = {"train/lr": lr, "train/samples_per_s": samples / max(1e-9, now - last_log)}
                    if self.thread_choice.threads:
                        extra["train/threads"] = self.thread_choice.threads
                    extra |= self.adaptive.scalars()
                    if self.device.type == "cuda":
                        extra["train/peak_gpu_memory_gb"] = (
                            torch.cuda.max_memory_allocated(self.device) / 2**30
                        )
                    self.logger.scalars(self.step, {**means, **extra})
                    self.logger.expert_usage(self.step, means)
                    last_log = now
                    window.clear()
                if self.step % cfg.log.checkpoint_every_steps == 0 and (
                    time.monotonic() - self._last_save_time >= cfg.log.checkpoint_min_seconds
                ):
                    self._save(LATEST, started)
                if self.step >= stop or self._stop_signal is not None:
                    break
            # an epoch ends when its batches are done, or when a step budget (optim.max_steps)
            # ends training inside it: that last partial epoch gets the final evaluation
            if self.batch_in_epoch >= self.steps_per_epoch or self.step >= self.total_steps:
                self.epoch += 1
                self.batch_in_epoch = 0
                self._end_of_epoch(started)

    @contextlib.contextmanager
    def _stop_on_signals(self):
        """SIGTERM and the first Ctrl-C end training after the running step (saved, then
        TrainingInterrupted); a second Ctrl-C interrupts at once. Single-process runs in the main
        thread only: under `accelerate launch` every rank must stop at the same step."""
        previous = {}
        if self.accelerator.num_processes == 1 and threading.current_thread() is threading.main_thread():
            previous = {
                number: signal.signal(number, self._on_stop_signal)
                for number in (signal.SIGTERM, signal.SIGINT)
            }
        try:
            yield
        finally:
            for number, handler in previous.items():
                signal.signal(number, handler)

    def _on_stop_signal(self, number, frame) -> None:
        if self._stop_signal is not None and number == signal.SIGINT:
            raise KeyboardInterrupt
        self._stop_signal = number
        progress_write(
            f"{self.note_prefix}{signal.Signals(number).name}: stopping after step {self.step + 1} "
            "(saving latest); Ctrl-C again to stop at once"
        )

    def _adapt(self) -> None:
        """The adaptive MoE's measurement and decisions for this step; the EMA copy routes as
        the trained model does from the same step on."""
        trained = self.accelerator.unwrap_model(self.model)
        note = self.adaptive.after_step(self.step, trained)
        self.ema.model.moe.pruned.copy_(trained.moe.pruned)
        if note and self.is_main:
            progress_write(self.note_prefix + note)

    def _batches(self, epoch: int) -> list[list[int]]:
        """This process's batches of window indices in epoch `epoch`."""
        cfg, world, rank = self.config, self.accelerator.num_processes, self.accelerator.process_index
        order = np.random.default_rng([cfg.seed, epoch]).permutation(len(self.train_set))
        bs = cfg.optim.batch_size
        batches = [order[i * bs : (i + 1) * bs].tolist() for i in range(self.steps_per_epoch * world)]
        return batches[rank::world]

    def _batch_demos(self, epoch: int, batch: int) -> list[str]:
        names, windows = self.train_set.episodes.names, self.train_set.windows
        return sorted({names[int(windows[i][0])] for i in self._batches(epoch)[batch]})

    def _loader(self, epoch: int, skip: int):
        mine = self._batches(epoch)[skip:]
        # the dataset's __getitems__ returns the batch already stacked: collate passes it through
        return torch.utils.data.DataLoader(
            self.train_set,
            batch_sampler=mine,
            num_workers=self.config.data.num_workers,
            collate_fn=_batched,
            pin_memory=self.device.type == "cuda",
            persistent_workers=False,
        )

    def _end_of_epoch(self, started: float) -> None:
        cfg = self.config
        if self.valid_set is not None:
            self.logger.scalars(self.step, {"valid/loss": self._validation_loss()})
        last_epoch = self.epoch >= cfg.optim.num_epochs or self.step >= self.total_steps
        due = cfg.eval.every_epochs and (self.epoch % cfg.eval.every_epochs == 0 or last_epoch)
        if due and cfg.task is not None:
            self._evaluate()
            if self.history and self.history[-1]["score"] > self.best_score:
                self.best_score = self.history[-1]["score"]
                self._save(BEST, started)
            self._save(LATEST, started)  # an evaluation is too dear to repeat after a kill

    def _validation_loss(self) -> float:
        policy = self.ema.model
        loader = torch.utils.data.DataLoader(
            self.valid_set, batch_size=self.config.optim.batch_size, collate_fn=_batched
        )
        total, count = 0.0, 0
        with torch.no_grad(), _seeded(self.config.seed):
            for batch in loader:
                batch = _to_device(batch, self.device)
                _, logs = policy.compute_loss(batch)
                total += logs["diffusion_loss"] * len(batch["action"])
                count += len(batch["action"])
        return total / max(1, count)

    def _evaluate(self) -> None:
        cfg = self.config
        if self.is_main:
            out = self.run.epoch_eval_dir(self.epoch)
            # sampling in the precision `auto` picks for inference (fp32 on a CPU: its fast path is quicker)
            apply_precision(self.ema.model, AUTO_PRECISION, self.device)
            result = evaluate(
                self.ema.model,
                task=cfg.task,
                episodes=cfg.eval.episodes,
                conditions=cfg.eval.conditions,
                workers=cfg.eval.workers,
                sampler=cfg.eval.sampler,
                num_inference_steps=cfg.eval.num_inference_steps,
                seed=cfg.seed,
                max_steps=cfg.eval.max_steps,
                progress=True,
                video_dir=out / "videos" if cfg.eval.videos else None,
                videos_per_condition=cfg.eval.videos,
            )
            self.ema.model.set_precision(cfg.precision)  # validation losses in the run's own precision
            result.save(out)
            rates = {c: s["success_rate"] for c, s in result.summary.items()}
            entry = {
                "step": self.step,
                "epoch": self.epoch,
                "success": rates,
                "score": sum(rates.values()) / len(rates),
            }
            self.history.append(entry)
            self.logger.scalars(self.step, {f"eval/{c}/success_rate": r for c, r in rates.items()})
        self.accelerator.wait_for_everyone()

    def _save(self, name: str, started: float) -> None:
        position = (name, self.step, self.epoch, self.batch_in_epoch)
        if position == self._last_saved:  # e.g. the final epoch's end, then the end of fit()
            return
        self._last_saved = position
        self.accelerator.wait_for_everyone()
        if self.is_main:
            self.wall_seconds = self.wall_time + time.perf_counter() - started
            state = {
                "step": self.step,
                "epoch": self.epoch,
                "batch_in_epoch": self.batch_in_epoch,
                "ema_step": self.ema.step,
                "history": self.history,
                "best_score": self.best_score,
                "wall_time": self.wall_seconds,
                "log_window": self.log_window,
                "adaptive": self.adaptive.state_dict(),
            }
            unwrapped = self.accelerator.unwrap_model(self.model)
            save_training_checkpoint(
                self.run.checkpoint(name),
                self.ema.model,
                unwrapped.state_dict(),
                self.optimizer.state_dict(),
                state,
            )
            write_text_atomic(self.run.summary_path, json.dumps(self._summary(), indent=1) + "\n")
        self._last_save_time = time.monotonic()
        self.accelerator.wait_for_everyone()

    def _summary(self) -> dict[str, Any]:
        conditions = sorted({c for h in self.history for c in h["success"]})
        return {
            "step": self.step,
            "epoch": self.epoch,
            "total_steps": self.total_steps,
            "precision": self.config.precision,
            "evaluations": len(self.history),
            # the paper's metric: the best success over evaluations during training
            "max_success": {c: max(h["success"].get(c, 0.0) for h in self.history) for c in conditions},
            "last_success": self.history[-1]["success"] if self.history else {},
            "best_score": self.best_score if self.history else None,
            # training wall time up to the last checkpoint, evaluations during training included
            "wall_seconds": round(self.wall_seconds, 1),
        } | ({"adaptive": self.adaptive.summary()} if self.adaptive.enabled else {})

    def _check_replicas(self) -> None:
        """Multi-process runs: record a checksum of every replica's weights (they must agree)."""
        if self.accelerator.num_processes == 1:
            return
        model = self.accelerator.unwrap_model(self.model)
        checksum = torch.stack([p.detach().double().sum() for p in model.parameters()]).sum().reshape(1)
        sums = self.accelerator.gather(checksum.to(self.device)).tolist()
        self.logger.record({"step": self.step, "replica_checksums": sums})

    def _trim_metrics(self) -> None:
        """On resume, drop metric lines logged after the checkpoint (they will be logged again)."""
        path = self.run.metrics_path
        if not path.exists():
            return
        kept = []
        for line in path.read_text().splitlines():
            try:
                if json.loads(line).get("step", 0) <= self.step:
                    kept.append(line)
            except ValueError:  # a line cut short by the kill
                pass
        write_text_atomic(path, "".join(line + "\n" for line in kept))


def _next_second_after(tb_dir: Path) -> None:
    """TensorBoard reads a run's event files in name order, and a name is the second it was opened
    followed by a per-process counter compared as text (".9" after ".10"). A resume's purge only
    hides the dropped steps if its file sorts last, so it must not open in the second of the last one."""
    opened = [
        int(p.name.split(".")[3])
        for p in tb_dir.glob("events.out.tfevents.*")
        if p.name.split(".")[3].isdigit()
    ]
    if opened and (wait := max(opened) + 1 - time.time()) > 0:
        time.sleep(wait)


class _Logger:
    """metrics.jsonl always, TensorBoard unless disabled, W&B when asked; main process only."""

    def __init__(self, run_dir: Path, config, enabled: bool, purge_step: int | None = None):
        self.enabled = enabled
        self.path = RunFolder(run_dir).metrics_path
        self.tb = self.wandb = None
        if not enabled:
            return
        if config.log.tensorboard:
            from torch.utils.tensorboard import SummaryWriter  # loads TensorBoard: only when logging to it

            _next_second_after(run_dir / "tb")
            self.tb = SummaryWriter(str(run_dir / "tb"), purge_step=purge_step)
        if config.log.wandb:
            try:
                import wandb
            except ImportError:
                raise ConfigError(
                    "log.wandb=true needs the wandb extra: pip install 'moedp[wandb]'"
                ) from None
            self.wandb = wandb.init(
                project=config.log.wandb_project,
                name=run_dir.name,
                id=run_dir.name,
                dir=str(run_dir),
                config=config.to_dict(),
                resume="allow",
            )

    def record(self, entry: dict[str, Any]) -> None:
        if self.enabled:
            with open(self.path, "a") as f:
                f.write(json.dumps(entry) + "\n")

    def expert_usage(self, step: int, means: dict[str, float]) -> None:
        """TensorBoard's distribution of top-k assignments over experts (the `train/expert_usage/<i>`
        scalars as one histogram, x = expert index): which experts the router uses, over time."""
        shares = [means[k] for k in sorted(means) if k.startswith("train/expert_usage/")]
        if not self.enabled or self.tb is None or not shares:
            return
        counts = np.round(np.asarray(shares) * 10_000).astype(np.int64)
        self.tb.add_histogram(
            "train/expert_usage",
            np.repeat(np.arange(len(shares)), counts),
            step,
            bins=np.arange(len(shares) + 1) - 0.5,
        )
        self.tb.flush()

    def scalars(self, step: int, values: dict[str, float]) -> None:
        if not self.enabled:
            return
        self.record({"step": step, **values})
        for key, value in values.items():
            if self.tb is not None:
                self.tb.add_scalar(key, value, step)
        if self.tb is not None:
            self.tb.flush()
        if self.wandb is not None:
            self.wandb.log(values, step=step)


def _check_finite_episodes(episodes, path: Path) -> None:
    """DataError naming every key (and its first demos) holding NaN or inf, or a value beyond
    +-MAX_ABS_VALUE (no robot reports or takes one: a unit bug or a corrupted file, and normalised
    it would squash every other value of the key to one point), before training."""
    from moedp.policy.finite import MAX_ABS_VALUE

    def demos_of(rows: np.ndarray) -> str:
        demos = sorted(
            {episodes.names[int(np.searchsorted(episodes.bounds[:, 1], r, side="right"))] for r in rows}
        )
        return f"{', '.join(demos[:5])}{' ...' if len(demos) > 5 else ''}"

    non_finite, absurd = [], []
    for key, values in [*episodes.obs.items(), ("actions", episodes.actions)]:
        if values.dtype.kind != "f":
            continue
        flat = values.reshape(len(values), -1)
        finite = np.isfinite(flat)
        bad_rows = np.flatnonzero(~finite.all(axis=1))
        if len(bad_rows):
            non_finite.append(f"{key}: {len(bad_rows)} step(s) in demo(s) {demos_of(bad_rows)}")
        large = finite & (np.abs(np.where(finite, flat, 0)) > MAX_ABS_VALUE)
        large_rows = np.flatnonzero(large.any(axis=1))
        if len(large_rows):
            peak = float(np.abs(flat[large]).max())
            absurd.append(
                f"{key}: {len(large_rows)} step(s) in demo(s) {demos_of(large_rows)}, up to {peak:.3g}"
            )
    if non_finite:
        raise DataError(
            f"{path} holds NaN or inf values ({'; '.join(non_finite)}); "
            "fix or drop those demos (data.num_demos, data filter keys)"
        )
    if absurd:
        raise DataError(
            f"{path} holds values beyond +-{MAX_ABS_VALUE:g} ({'; '.join(absurd)}); "
            "no robot reports or takes such a value: fix or drop those demos (data.num_demos, data "
            "filter keys)"
        )


def _batched(batch):
    """collate_fn for SequenceDataset.__getitems__, which returns whole batches."""
    return batch


def _to_device(batch, device):
    if isinstance(batch, dict):
        return {k: _to_device(v, device) for k, v in batch.items()}
    return batch.to(device, non_blocking=True)


class _seeded:
    """Run a block under a fixed torch seed without disturbing the global RNG stream."""

    def __init__(self, seed: int):
        self.seed = seed

    def __enter__(self):
        self.state = torch.get_rng_state()
        torch.manual_seed(self.seed)

    def __exit__(self, *exc):
        torch.set_rng_state(self.state)
