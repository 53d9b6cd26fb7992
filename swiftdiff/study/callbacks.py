"""The callbacks a trial adds to its stage-2 training: the estimated objective reported to the
pruner at its rungs (and said in the worker's log), and a lone last trial on a CPU host taking the
cores the host's other workers left idle."""

import time
from collections.abc import Callable

import optuna
import torch
from optuna.trial import TrialState
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

from swiftdiff.progress import log_line
from swiftdiff.records import StudentTiming, read_trial
from swiftdiff.scoring import StudentScorer
from swiftdiff.study.spec import StudySpec
from swiftdiff.timing import all_cores
from swiftdiff.training.loop import Callback, TrainingRun


class ReportObjective(Callback):
    """Reports the estimated objective every `every` epochs, says so in the worker's log, and lets
    the pruner stop the trial (recording the epoch it stopped at). With `average_decay`, the
    estimate is that of an exponential moving average of the weights (this decay a step) rather
    than of the weights themselves: mid-schedule, a higher learning rate leaves the weights noisier,
    and their estimate ranks the students by learning rate instead of by where they end."""

    def __init__(
        self, trial: optuna.Trial, scorer: StudentScorer, spec: StudySpec, timing: StudentTiming, every: int,
        record: Callable[..., None], average_decay: float | None = None,
    ) -> None:  # fmt: skip
        self.trial, self.scorer, self.spec, self.timing, self.every = trial, scorer, spec, timing, every
        self.record, self.average_decay = record, average_decay
        self.started, self.first_epoch = time.monotonic(), 0
        self.average: AveragedModel | None = None

    def on_train_start(self, run: TrainingRun) -> None:
        self.started, self.first_epoch = time.monotonic(), run.state.epoch
        if self.average_decay is not None:  # a resumed trial's average starts again where it resumes
            self.average = AveragedModel(run.model, multi_avg_fn=get_ema_multi_avg_fn(self.average_decay))

    def on_step(self, run: TrainingRun) -> None:
        if self.average is not None:
            self.average.update_parameters(run.model)

    def on_epoch_end(self, run: TrainingRun) -> None:
        epoch, epochs = run.state.epoch, run.settings.epochs
        if epoch % self.every:
            return
        judged = run.model if self.average is None else self.average.module
        value = self.scorer.estimate(judged, case=self.spec.case, weights=self.spec.weights, timing=self.timing)
        self.trial.report(value, step=epoch)
        pruned = self.trial.should_prune()
        elapsed = time.monotonic() - self.started
        left = f", about {elapsed / (epoch - self.first_epoch) * (epochs - epoch):.0f} s left" if epoch < epochs else ""
        log_line(f"trial {self.trial.number}: epoch {epoch} of {epochs} ({elapsed:.0f} s{left}), loss "
                 f"{run.state.epoch_loss:.4g}, estimated {self.spec.objectives[0]} {value:.4g}"
                 f"{'; pruned' if pruned else ''}")  # fmt: skip
        if pruned:
            self.record(self.trial, pruned_at_epoch=epoch)
            raise optuna.TrialPruned(f"pruned at epoch {epoch} (estimated objective {value:.4g})")


class ShareIdleCores(Callback):
    """On a CPU, a trial that is the last one running on its host trains on every core the host's
    other workers left idle (the demo's 2 workers: the round's last trial on both cores, not one
    while the other waits), and goes back to its own share once another trial starts there. The
    student's latency comes from the latency table, so its timing does not change with this."""

    def __init__(self, study: optuna.Study, trial: optuna.Trial, host: str, share: int) -> None:
        self.study, self.trial, self.host, self.share = study, trial, host, share
        self.cores = all_cores()

    def on_train_start(self, run: TrainingRun) -> None:
        torch.set_num_threads(self.share)

    def on_epoch_end(self, run: TrainingRun) -> None:
        others = [t for t in self.study.get_trials(deepcopy=False, states=(TrialState.RUNNING,))
                  if t.number != self.trial.number and read_trial(t).host == self.host]  # fmt: skip
        wanted = self.share if others else self.cores
        if torch.get_num_threads() != wanted:
            log_line(f"trial {self.trial.number}: {wanted} thread(s) from epoch {run.state.epoch + 1}"
                     f"{'' if others else ' (the last trial running on this host)'}")  # fmt: skip
            torch.set_num_threads(wanted)

    def on_train_end(self, run: TrainingRun) -> None:
        torch.set_num_threads(self.share)
