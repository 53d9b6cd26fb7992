"""One plain training loop for every stage; side effects come in as callbacks.

The loop owns the optimiser (AdamW), the learning-rate schedule (linear warm-up over the first
10 % of the steps, then cosine annealing to zero), the optional clipping of the gradients' global
norm, the optional EMA of the weights, and the random
generators, and can save and restore all of them so an interrupted run resumes where it stopped.
A stage provides `compute_loss(run)`, which draws its own batch from `run.rng` / `run.torch_rng`.
Each step runs inside `step_context()`: a study worker passes its host gate's shared hold there,
so that no step runs while another worker of the host times (swiftdiff/host_gate.py).
"""

import copy
import math
from collections.abc import Callable, Sequence
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from swiftdiff.checkpoint import save_torch_file
from swiftdiff.errors import SwiftDiffError
from swiftdiff.presets import TrainSettings
from swiftdiff.progress import ProgressLines, progress_bar


class DivergedError(SwiftDiffError):
    """The loss became NaN or infinite, or ran away from its best (`LossWatch`): the run is stopped
    rather than reporting what a blown-up model scores."""


# A run has diverged when its last epoch's mean loss ends above DIVERGED_FACTOR times the best
# epoch's mean: an exploded run ends orders of magnitude up (a stage-2 run on real motion ended at
# 717 against 0.61). It is judged at the end, not on the way: the tiny preset on the synthetic
# default spikes to 74x its best at the end of its warm-up and then converges to its best result.
DIVERGED_FACTOR = 10.0


class StopTraining(Exception):
    """A callback's way to end training early (pruning raises its own exception instead)."""


def warmup_cosine(total_steps: int, warmup_steps: int) -> Callable[[int], float]:
    def factor(step: int) -> float:
        if step < warmup_steps:
            return (step + 1) / warmup_steps
        progress = (step - warmup_steps) / max(1, total_steps - warmup_steps)
        return 0.5 * (1.0 + math.cos(math.pi * min(progress, 1.0)))

    return factor


class EMA:
    """Exponential moving average of a model's weights (the teacher samples with it)."""

    def __init__(self, model: nn.Module, decay: float) -> None:
        self.decay = decay
        self.model = copy.deepcopy(model).eval().requires_grad_(False)

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        for average, current in zip(self.model.state_dict().values(), model.state_dict().values(), strict=True):
            if average.dtype.is_floating_point:
                average.lerp_(current, 1.0 - self.decay)
            else:
                average.copy_(current)


@dataclass
class TrainState:
    epoch: int = 0  # epochs finished
    step: int = 0  # optimiser steps taken
    epoch_loss: float = float("nan")  # mean loss of the last finished epoch
    last_loss: float = float("nan")
    best_loss: float = float("inf")  # the lowest epoch mean so far
    best_epoch: int = 0
    epochs_above: int = 0  # epochs in a row above DIVERGED_FACTOR times the best


def watch_loss(state: TrainState, lr: float, final: bool) -> None:
    """After each epoch: track the best epoch mean; after the last, raise `DivergedError` where the
    loss ended far above it (`DIVERGED_FACTOR`)."""
    if state.epoch_loss < state.best_loss:
        state.best_loss, state.best_epoch = state.epoch_loss, state.epoch
    above = state.best_loss > 0 and state.epoch_loss > DIVERGED_FACTOR * state.best_loss  # losses here are >= 0
    state.epochs_above = state.epochs_above + 1 if above else 0
    if final and state.epochs_above:
        raise DivergedError(
            f"training diverged at epoch {state.epoch}: loss {state.epoch_loss:.4g} against {state.best_loss:.4g} "
            f"at epoch {state.best_epoch}; try a lower learning rate than {lr:g}"
        )


class Callback:
    """Hooks the loop calls; override what you need. Raising from a hook stops the run."""

    def on_train_start(self, run: "TrainingRun") -> None: ...

    def on_step(self, run: "TrainingRun") -> None: ...

    def on_epoch_end(self, run: "TrainingRun") -> None: ...

    def on_train_end(self, run: "TrainingRun") -> None: ...


class EagerAdamW(torch.optim.AdamW):
    """torch's AdamW without the hooks that keep TorchDynamo out of it: torch wraps an optimiser's
    `step` and its param-group and state methods, and those wrappers import torch._dynamo on first
    use, 1.2-1.6 s of CPU in every process that trains (a third of a study worker's start-up; this
    project never compiles a training step). The same functions underneath, so the same updates and
    state (tests/training/test_loop.py checks both against torch.optim.AdamW)."""

    add_param_group = torch.optim.Optimizer.add_param_group.__wrapped__
    zero_grad = torch.optim.Optimizer.zero_grad.__wrapped__
    state_dict = torch.optim.Optimizer.state_dict.__wrapped__
    load_state_dict = torch.optim.Optimizer.load_state_dict.__wrapped__

    @torch.no_grad()
    def step(self, closure: Callable[[], float] | None = None) -> float | None:
        return torch.optim.AdamW.step.__wrapped__(self, closure)


class TrainingRun:
    def __init__(
        self,
        model: nn.Module,
        settings: TrainSettings,
        compute_loss: Callable[["TrainingRun"], torch.Tensor],
        *,
        seed: int,
        ema_decay: float | None = None,
        callbacks: Sequence[Callback] = (),
        step_context: Callable[[], AbstractContextManager] = nullcontext,
    ) -> None:
        self.model = model
        self.step_context = step_context
        self.settings = settings
        self.compute_loss = compute_loss
        self.callbacks = list(callbacks)
        self.total_steps = settings.epochs * settings.steps_per_epoch
        self.optimizer = EagerAdamW(model.parameters(), lr=settings.lr, weight_decay=settings.weight_decay)
        warmup = max(1, round(settings.warmup_fraction * self.total_steps))
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(self.optimizer, warmup_cosine(self.total_steps, warmup))
        self.ema = EMA(model, ema_decay) if ema_decay is not None else None
        self.rng = np.random.default_rng(seed)
        self.torch_rng = torch.Generator().manual_seed(seed)
        self.state = TrainState()

    def _trigger(self, hook: str) -> None:
        for callback in self.callbacks:
            getattr(callback, hook)(self)

    def fit(self) -> TrainState:
        settings = self.settings
        self._trigger("on_train_start")
        while self.state.epoch < settings.epochs:
            self.model.train()
            total = 0.0
            for _ in range(settings.steps_per_epoch):
                with self.step_context():
                    value = self._step()
                self.state.step += 1
                self.state.last_loss = value
                total += value
                self._trigger("on_step")
            self.state.epoch += 1
            self.state.epoch_loss = total / settings.steps_per_epoch
            watch_loss(self.state, settings.lr, final=self.state.epoch == settings.epochs)
            try:
                self._trigger("on_epoch_end")
            except StopTraining:
                break
        self.model.eval()
        self._trigger("on_train_end")
        return self.state

    def _step(self) -> float:
        loss = self.compute_loss(self)
        value = loss.item()
        if not math.isfinite(value):
            raise DivergedError(
                f"training diverged: the loss became {value} at epoch {self.state.epoch + 1}, "
                f"step {self.state.step + 1} (learning rate {self.scheduler.get_last_lr()[0]:.3g}); "
                f"try a lower learning rate than {self.settings.lr:g}"
            )
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if self.settings.grad_clip is not None:
            nn.utils.clip_grad_norm_(self.model.parameters(), self.settings.grad_clip)
        self.optimizer.step()
        self.scheduler.step()
        if self.ema is not None:
            self.ema.update(self.model)
        return value

    @property
    def final_model(self) -> nn.Module:
        """The weights to keep: the EMA's when there is one."""
        return self.ema.model if self.ema is not None else self.model

    def state_dict(self) -> dict:
        return {
            "model": self.model.state_dict(),
            "ema": self.ema.model.state_dict() if self.ema is not None else None,
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "epoch": self.state.epoch,
            "step": self.state.step,
            "epoch_loss": self.state.epoch_loss,
            "best_loss": self.state.best_loss,
            "best_epoch": self.state.best_epoch,
            "epochs_above": self.state.epochs_above,
            "rng": self.rng.bit_generator.state,
            "torch_rng": self.torch_rng.get_state(),
        }

    def load_state_dict(self, saved: dict) -> None:
        self.model.load_state_dict(saved["model"])
        if self.ema is not None and saved.get("ema") is not None:
            self.ema.model.load_state_dict(saved["ema"])
        self.optimizer.load_state_dict(saved["optimizer"])
        self.scheduler.load_state_dict(saved["scheduler"])
        self.state = TrainState(
            epoch=saved["epoch"], step=saved["step"], epoch_loss=saved["epoch_loss"],
            best_loss=saved.get("best_loss", float("inf")), best_epoch=saved.get("best_epoch", 0),
            epochs_above=saved.get("epochs_above", 0),
        )  # fmt: skip
        self.rng.bit_generator.state = saved["rng"]
        self.torch_rng.set_state(saved["torch_rng"])


class ProgressBar(Callback):
    """A bar over epochs with the running loss (lines where stderr is no terminal)."""

    def __init__(self, description: str, *, disable: bool = False) -> None:
        self.description, self.disable = description, disable
        self.bar: ProgressLines | None = None  # or tqdm's bar, with the same interface

    def on_train_start(self, run: TrainingRun) -> None:
        self.bar = progress_bar(
            total=run.settings.epochs, initial=run.state.epoch, desc=self.description,
            unit="epoch", disable=self.disable, dynamic_ncols=True, leave=False,
        )  # fmt: skip

    def on_epoch_end(self, run: TrainingRun) -> None:
        self.bar.update(1)
        self.bar.set_postfix(loss=f"{run.state.epoch_loss:.4g}")

    def on_train_end(self, run: TrainingRun) -> None:
        if self.bar is not None:
            self.bar.close()


class ResumeCheckpoint(Callback):
    """Saves the whole run every `every` epochs (and at the end) to one file, atomically, with a
    signature naming the run it belongs to, so a run started with other settings starts afresh."""

    def __init__(self, path: Path, *, signature: str = "", every: int = 1) -> None:
        self.path, self.signature, self.every = path, signature, max(1, every)

    def _save(self, run: TrainingRun) -> None:
        save_torch_file(self.path, {**run.state_dict(), "signature": self.signature})

    def on_epoch_end(self, run: TrainingRun) -> None:
        if run.state.epoch % self.every == 0:
            self._save(run)

    def on_train_end(self, run: TrainingRun) -> None:
        self._save(run)
