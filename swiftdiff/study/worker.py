"""A study worker: loads the teacher and the data once, then runs trials until the study's budget
of finished trials is reached across all workers.

Each trial is one stage-2 distillation scored by its case: eq. 10, eq. 11-14, or for pareto the
pair (Ratio_err of eq. 11, inference time in ms), whose trade-off the user picks. The budget is
exact: a trial that finds, once created, that earlier live or finished trials already fill the
budget ends at once as failed ("surplus") instead of training, so concurrent workers never
overshoot. The trial's student checkpoint is stored with optuna.artifacts and every term of its
score is recorded as a user attribute.
"""

import gc
import math
import os
import socket
import tempfile
import time
import warnings
from pathlib import Path

import optuna
import torch
from optuna.trial import TrialState

from swiftdiff.checkpoint import save_checkpoint
from swiftdiff.distill import distill_student, student_run
from swiftdiff.figures import save_figure
from swiftdiff.figures.predictions import ModelFutures, prediction_grid, sample_futures
from swiftdiff.host_gate import HostGate, host_gate
from swiftdiff.prediction import Predictor, check_precision
from swiftdiff.presets import get_preset
from swiftdiff.progress import log_line
from swiftdiff.records import RANDOM_STARTUP, Origin, StudentTiming, TrialWriter, question, read_trial
from swiftdiff.scoring import StudentScorer
from swiftdiff.study.artifacts import ArtifactStore, one_line, study_artifacts
from swiftdiff.study.callbacks import ReportObjective, ShareIdleCores
from swiftdiff.study.inputs import spec_data, study_teacher
from swiftdiff.study.latency import DRIFT_WARNING, LatencyTable, TableUse
from swiftdiff.study.notes import notes_beside_preset, study_note, trial_note
from swiftdiff.study.outages import heartbeat_failures_in_one_line, root_cause, wait_for_the_database
from swiftdiff.study.reading import failure_reason, run_summary
from swiftdiff.study.sampling import drawn_at_random, trial_seed
from swiftdiff.study.spec import PARAMETERS, StudySpec
from swiftdiff.study.stopping import StopSignal, StopWhenAsked
from swiftdiff.study.storage import StorageError, StorageSession
from swiftdiff.study.studies import OpenStudy, StudyError, open_study
from swiftdiff.teachers.entry import CachedTeacher
from swiftdiff.timing import all_cores
from swiftdiff.training.loop import Callback, DivergedError

FINISHED = (TrialState.COMPLETE, TrialState.PRUNED)
LIVE = (TrialState.RUNNING, TrialState.WAITING, *FINISHED)
WAIT_POLL_S = 1.0
# Another worker finished the trial first: it failed it while this one's heartbeat was late (and
# runs its parameters again).
FAILED_ELSEWHERE = "another worker finished the trial first (this worker's heartbeat came late)"


def finished_trials(study: optuna.Study) -> int:
    return len(study.get_trials(deepcopy=False, states=FINISHED))


class Objective:
    def __init__(self, opened: OpenStudy, teacher: CachedTeacher, home: Path, device: torch.device,
                 stop: StopSignal, artifacts: ArtifactStore, gate: HostGate) -> None:  # fmt: skip
        self.study, self.spec, self.session = opened.study, opened.spec, opened.session
        self.teacher, self.home, self.device, self.stop = teacher, home, device, stop
        self.artifacts = artifacts
        spec = self.spec
        check_precision(spec.timing.precision, device)
        self.data = spec_data(spec, home)
        recorded = opened.record.data_fingerprint
        if recorded and self.data.fingerprint != recorded:  # data is not shipped: each host has its own copy
            where = spec.data or f"the synthetic default in {home}"
            raise StudyError(
                f"the data at {where} on this host is not the study's (fingerprint {self.data.fingerprint[:16]} "
                f"here, {recorded[:16]} in the study): every host needs the same files there"
            )
        teacher.check_data(self.data)
        self.gate = gate
        validation = teacher.study_validation(
            device, pairs=spec.validation.pairs, acc_samples=spec.validation.acc_samples, gate=self.gate
        )
        self.scorer = StudentScorer(
            teacher, device, timing=spec.timing, gate=self.gate, validation=validation,
        )  # fmt: skip
        self.host = socket.gethostname()
        self.worker = f"{self.host}:{os.getpid()}"
        self.threads = torch.get_num_threads()  # this worker's share of the host's cores (launch's plan)
        self.latency = LatencyTable(opened.session, opened.study, home, host=self.host, device=str(device))
        self.answered: optuna.Trial | None = None  # the last trial this worker ran
        self.epochs = student_run(get_preset(spec.preset), **spec.training.overrides()).settings.epochs
        self.teacher_futures: ModelFutures | None = None  # for each trial's figure

    def _surplus(self, trial: optuna.Trial) -> bool:
        earlier = [t for t in self.study.get_trials(deepcopy=False, states=LIVE) if t.number < trial.number]
        return len(earlier) >= self.spec.trials

    def _suggest(self, trial: optuna.Trial) -> dict[str, float]:
        params = {}
        for name, kind in PARAMETERS.items():
            p = self.spec.search_space[name]
            if kind is float:
                params[name] = trial.suggest_float(name, p.low, p.high, log=p.log)
            else:
                params[name] = trial.suggest_int(name, int(p.low), int(p.high), step=p.step or 1, log=p.log)
        return params

    def _no_value(self) -> tuple[float, ...]:
        """What a trial that trained nothing returns: NaN for each objective, which fails it."""
        return (math.nan,) * len(self.spec.objectives)

    def _diverged(self, trial: optuna.Trial, reason: str) -> tuple[float, ...]:
        """A student whose training diverged completes with the worst value the search can be told
        (the top of the band above holding the last pose), so the GP learns that its region is bad;
        it has no checkpoint, and `best`, `export` and `report` pass it over. With two objectives
        there is no such value, and the trial fails."""
        if len(self.spec.objectives) > 1:
            self._record(trial, failure=reason)
            return self._no_value()
        worst = (math.inf,) * len(self.spec.objectives)
        self._record(trial, diverged=reason)
        return self.scorer.searched_values(worst, self.spec.case, self.spec.weights)

    def _architecture_timing(self, trial: optuna.Trial, params: dict[str, float]) -> TableUse:
        """The student's timing (and in the realtime case its latency, the sampler's constraint:
        `latency_ms` and `feasible`, read by swiftdiff/study/sampling.py) from the study's
        latency table, measured there first where this host has not timed the architecture."""
        layers, width = params["num_layers"], params["latent_dim"]
        realtime = self.spec.realtime if self.spec.case == "realtime" else None

        def latency() -> dict:
            return self.scorer.latency(layers, width, samples=realtime.samples, runs=realtime.runs,
                                       quantile=realtime.quantile)  # fmt: skip

        use = self.latency.use(
            trial.number, layers, width, time=lambda: self.scorer.time(self.scorer.untrained(layers, width)),
            latency=latency if realtime else None,
        )  # fmt: skip
        self._record(trial, latency_entry=use.key, latency_timed_here=use.timed_here)
        timing = use.timing
        if use.timed_here and timing.timing_noisy:
            log_line(f"trial {trial.number}: its timing stayed noisy (paired ratios spread "
                     f"{timing.timing_spread:.2f} over {len(timing.timing_ratios)} pairs); Ratio_inf "
                     f"{timing.ratio_inf:.4g} is a median")  # fmt: skip
        if use.drift is not None:
            self._record(trial, latency_drift=use.drift)
            if abs(use.drift) > DRIFT_WARNING:
                log_line(f"trial {trial.number}: {layers} x {width} timed again {use.drift:+.0%} off the latency "
                         "table's Time_s / Time_t; the table keeps its first timing")  # fmt: skip
        if realtime:
            feasible = use.latency.latency_ms <= realtime.budget_ms
            self._record(trial, latency=use.latency, latency_budget_ms=realtime.budget_ms, feasible=feasible)
        return use

    def _over_budget(self, trial: optuna.Trial, use: TableUse) -> tuple[float, ...]:
        """A realtime trial whose architecture the latency table puts over the deadline: not
        trained; it completes with the worst value the search can be told, beside its constraint."""
        realtime = self.spec.realtime
        self._record(trial, untrained=f"over the latency budget: {use.latency.latency_ms:.3g} ms at quantile "
                                      f"{realtime.quantile:g} against {realtime.budget_ms:g} ms")  # fmt: skip
        return self.scorer.searched_values((math.inf,), self.spec.case, self.spec.weights)

    def _ask_again(self, trial: optuna.Trial, params: dict[str, float], origin: Origin, proposed_by: str) -> None:
        """A trial whose checkpoint could not be stored runs its parameters again (the disk may have
        room, the store may be back, by then); `budget.max_failed` stops a worker whose store stays
        away, leaving the retry waiting for the next one."""
        first = read_trial(trial).retry_of
        asked = question(origin, proposed_by, retry_of=trial.number if first is None else first)
        with self.session.failures("enqueue a retry in"):
            self.study.enqueue_trial(params, user_attrs=asked)

    def _versus_preset(self, trial: optuna.Trial, searched: tuple[float, ...]) -> None:
        """`versus_preset`: this trial's value minus the preset's own student's (negative: better),
        once that one has completed, so the dashboard shows what each trial earned."""
        if len(searched) > 1:
            return
        if read_trial(trial).is_preset:
            self._record(trial, versus_preset=0.0)
            self._note_beside_preset(searched[0])
            return
        done = [t for t in self.study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
                if (record := read_trial(t)).is_preset and record.trained]  # fmt: skip
        if done:
            self._record(trial, versus_preset=searched[0] - done[0].value)

    def _note_beside_preset(self, preset_value: float) -> None:
        """The trials that completed before the preset's own student get its comparison in their
        notes; one the database does not take is said in the log."""
        try:
            trials = self.study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
            notes = notes_beside_preset(trials, preset_value, metrics=self.spec.objectives, epochs=self.epochs)
            for trial_id, body in notes.items():
                self.session.save_finished_trial_note(self.study, trial_id, body)
        except Exception as error:  # notes: never in the way of the preset's own answer
            log_line(f"the notes of the trials finished before the preset's were not rewritten ({one_line(error)})")

    def _record(self, trial: optuna.Trial, **fields: object) -> None:
        TrialWriter(self.session, trial)(**fields)

    def __call__(self, trial: optuna.Trial) -> tuple[float, ...]:
        self.answered = trial  # before it runs: a run that breaks off because the trial finished elsewhere counts
        values = None
        try:
            values = self._run(trial)
            return values
        finally:
            self._note(trial, values)

    def _upload_figure(self, trial: optuna.Trial, student: Predictor) -> None:
        """A small figure of the trial's student beside its teacher on the middle validation window
        (3 futures each), an image artifact the dashboard previews. Not drawn is said in the log."""
        windows = self.data.windows("val")
        index = len(windows) // 2
        params = trial.params
        name = f"SwiftDiff {params['num_layers']} x {params['latent_dim']}"

        def futures(model: str, predictor: Predictor) -> ModelFutures:
            (drawn,) = sample_futures({model: predictor}, windows[index], self.data.config, samples=3, seed=0)
            return drawn

        try:
            with tempfile.TemporaryDirectory() as folder, self.gate.computing():
                if self.teacher_futures is None:  # the same window and noise every trial: drawn once
                    self.teacher_futures = futures("one-step TransFusion", self.scorer.one_step)
                models = [self.teacher_futures, futures(name, student)]
                grid = prediction_grid(windows[index], self.data.config, models,
                                       title=f"trial {trial.number}: validation window {index}")  # fmt: skip
                (path,) = save_figure(grid, Path(folder) / f"trial-{trial.number}-predictions", formats=("png",))
                self.session.upload_artifact(trial, path, self.artifacts)
        except Exception as error:  # a picture: whatever stops it, the trial and its checkpoint stand
            log_line(f"trial {trial.number}: its prediction figure was not stored ({one_line(error)})")

    def _note(self, trial: optuna.Trial, values: tuple[float, ...] | None) -> None:
        """The trial's story as the dashboard shows it, however it ended; a note the database does
        not take is said in the log, and the trial goes on to be told."""
        try:
            stored = self.session.storage.get_trial(trial._trial_id)
            body = trial_note(stored, metrics=self.spec.objectives, epochs=self.epochs, values=values)
            self.session.save_note(trial, body)
        except Exception as error:  # in a `finally`: never in the way of the trial's own answer or error
            log_line(f"trial {trial.number}: its note was not written ({one_line(error)})")

    def told_elsewhere(self) -> bool:
        """Whether the trial this worker ran last was finished by another before its answer arrived:
        its heartbeat came late (a starved host, the database away) and another worker failed it."""
        if self.answered is None:
            return False
        return self.session.storage.get_trial(self.answered._trial_id).state.is_finished()

    def fail_cut_off(self) -> None:
        """After an outage, the trial this worker started last, if still RUNNING, is failed here and
        its parameters run again (as for a stale heartbeat): the outage cut it off wherever it was,
        in its training or inside `study.ask` before its objective ran. Optuna's heartbeat check
        passes over a RUNNING trial whose first heartbeat never reached the database: left alone,
        such a trial would hold its slot for ever and the study never end."""
        storage = self.session.storage
        trial_id, storage.started_trial_id = storage.started_trial_id, None
        if trial_id is None:
            return
        try:
            cut = storage.get_trial(trial_id)
            if cut.state != TrialState.RUNNING:
                return
            storage.set_trial_state_values(trial_id, state=TrialState.FAIL)
        except optuna.exceptions.UpdateFinishedTrialError:  # another worker failed it first
            return
        log_line(f"trial {cut.number}: cut off by the outage; failed here, its parameters to run again")
        retry = storage.get_heartbeat_stale_trial_callback()
        if retry is not None:
            retry(self.study, storage.get_trial(trial_id))

    def _run(self, trial: optuna.Trial) -> tuple[float, ...]:
        if self._surplus(trial):
            self._record(trial, surplus="the budget was already filled by earlier trials")
            return self._no_value()
        params = self._suggest(trial)
        sampler = self.spec.sampler.type
        startup = drawn_at_random(sampler, trial)
        asked = read_trial(trial)
        if asked.proposed_by:  # an enqueued question: the preset's own, a retry
            origin, proposed_by = asked.origin, asked.proposed_by
        else:
            origin, proposed_by = (Origin.RANDOM_START, RANDOM_STARTUP) if startup else (Origin.SAMPLER, sampler)
        self._record(trial, origin=origin, proposed_by=proposed_by, device=str(self.device), worker=self.worker)
        use = self._architecture_timing(trial, params)
        if self.spec.case == "realtime" and use.latency.latency_ms > self.spec.realtime.budget_ms:
            return self._over_budget(trial, use)
        training = self.spec.training
        run = student_run(
            get_preset(self.spec.preset), num_layers=params["num_layers"], latent_dim=params["latent_dim"],
            dropout=training.dropout, lr=params["lr"], **training.overrides(),
        )  # fmt: skip
        seed = trial_seed(self.spec.sampler.seed, trial.number) if training.seed is None else training.seed

        def callbacks(timing: StudentTiming) -> list[Callback]:
            hooks: list[Callback] = [StopWhenAsked(self.stop)]
            if self.device.type == "cpu" and self.threads < all_cores():
                hooks.append(ShareIdleCores(self.study, trial, self.host, self.threads))
            if self.spec.pruner is not None:
                every = max(1, run.settings.epochs // 10)
                hooks.append(ReportObjective(trial, self.scorer, self.spec, timing, every, self._record,
                                             self.spec.rung_average_decay))  # fmt: skip
            return hooks

        try:
            result = distill_student(
                self.teacher, self.data, run, device=self.device, seed=seed, callbacks=callbacks, progress=False,
                scorer=self.scorer, timing=use.timing,
            )  # fmt: skip
        except DivergedError as error:
            return self._diverged(trial, str(error).splitlines()[0])
        except torch.cuda.OutOfMemoryError as error:
            self._record(trial, failure=str(error).splitlines()[0])
            return self._no_value()
        terms = result.terms
        self._record(trial, terms=terms)
        saving = time.perf_counter()
        try:
            with tempfile.TemporaryDirectory() as folder, self.gate.computing():
                path = save_checkpoint(Path(folder) / f"trial-{trial.number}.pt", result.checkpoint)
                artifact_id = self.session.upload_artifact(trial, path, self.artifacts)
        except (OSError, StorageError) as error:  # a full or read-only disk, a store away: the trial fails, with why
            reason = error.strerror if isinstance(error, OSError) and error.strerror else str(error)
            self._record(trial, failure=f"the trial's checkpoint could not be stored: {reason.splitlines()[0]}")
            self._ask_again(trial, params, origin, proposed_by)
            return self._no_value()
        seconds = result.seconds | {"checkpoint": time.perf_counter() - saving}
        self._record(trial, seconds={phase: round(value, 2) for phase, value in seconds.items()})
        values = terms.objective(self.spec.case, self.spec.weights)
        searched = self.scorer.searched_values(values, self.spec.case, self.spec.weights)
        self._record(trial, artifact_id=artifact_id, objective=values)
        self._upload_figure(trial, result.predictor)
        self._versus_preset(trial, searched)
        if searched != values:
            self._record(trial, softened="worse than holding the last pose: the search sees it squashed above that")
        return searched


def next_step(study: optuna.Study, budget: int) -> str:
    """'done' when the budget of finished trials is reached; 'wait' while trials running elsewhere
    cover what is left (one of them may still fail and be retried); else 'run'."""
    trials = study.get_trials(deepcopy=False)
    finished = sum(t.state in FINISHED for t in trials)
    if finished >= budget:
        return "done"
    running = sum(t.state == TrialState.RUNNING for t in trials)
    waiting = sum(t.state == TrialState.WAITING for t in trials)
    return "run" if waiting or finished + running < budget else "wait"


def check_failures(study: optuna.Study, spec: StudySpec) -> None:
    """Stop once `budget.max_failed` trials failed (out of memory, a checkpoint not stored) or diverged."""
    failed = [t for t in study.get_trials(deepcopy=False) if failure_reason(t)]
    if len(failed) >= spec.max_failed:
        last = max(failed, key=lambda t: t.number)
        reason = failure_reason(last)
        raise StudyError(
            f"{len(failed)} trials of '{study.study_name}' failed or diverged (budget.max_failed is "
            f"{spec.max_failed}); the last, trial {last.number}: {reason}"
        )


def run_worker(
    name: str, session: StorageSession, *, home: Path, device: torch.device, threads: int | None = None,
    artifacts: str | None = None,
) -> int:
    """Run trials until the budget is reached; returns the number of trials this worker ran.
    SIGTERM or Ctrl-C ends the running trial as failed (never left RUNNING) and stops the worker.
    Checkpoints go to the study's artifact store, or to `artifacts` (a URL) where given."""
    if threads:
        torch.set_num_threads(threads)
    opened = open_study(name, session, heartbeat=True)
    study, spec = opened.study, opened.spec
    store = study_artifacts(opened.record, home, artifacts)
    store.check()
    teacher = study_teacher(opened.record, home, artifacts)
    poll = min(WAIT_POLL_S, spec.heartbeat.interval)  # the last trials finish elsewhere: notice soon
    ran = 0
    with StopSignal() as stop, heartbeat_failures_in_one_line(), host_gate(home) as gate:
        objective = Objective(opened, teacher, home, device, stop, store, gate)
        # What the worker holds for its life (modules, teacher, data) leaves the collector's view: the
        # full collection after each trial, which hands a trial's freed accelerator memory back before
        # the next one allocates, then scans only what trials made (a fifth of a micro trial before).
        gc.freeze()
        while True:
            try:
                step = next_step(study, spec.trials)
                if step == "done":
                    if ran:  # the study's note, from whichever worker ends last
                        write_study_note(opened)
                    return ran
                stop.check()
                if step == "wait":
                    stop.sleep(poll)
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
                        optuna.storages.fail_stale_trials(study)  # a dead worker's trial is failed and retried
                    continue
                check_failures(study, spec)
                ran += run_one_trial(study, objective)
            except Exception as error:  # Optuna lets a lost connection out as many kinds of error
                if not opened.session.reachable():
                    wait_for_the_database(opened.session, error, stop)
                    objective.fail_cut_off()
                elif isinstance(error, optuna.exceptions.UpdateFinishedTrialError):
                    log_line(f"{root_cause(error)}: {FAILED_ELSEWHERE}; going on")
                else:
                    raise


def write_study_note(opened: OpenStudy) -> None:
    """The study's note (launch's summary) for the dashboard; one the database does not take is said."""
    try:
        opened.session.save_note(opened.study, study_note(run_summary(opened.study, opened.spec.trials)))
    except Exception as error:  # the study is done whatever happens to its note
        log_line(f"the study's note was not written ({one_line(error)})")


def run_one_trial(study: optuna.Study, objective: Objective) -> int:
    """Run one trial; 1 if its value was recorded, 0 if another worker had failed it meanwhile
    (its heartbeat came late: a starved host, the database away), so the value had nowhere to go."""
    objective.answered = None
    try:
        study.optimize(objective, n_trials=1, gc_after_trial=True)
    except (ValueError, AssertionError) as error:  # Optuna's "Cannot tell a FAIL trial.", or its
        if not objective.told_elsewhere():  # "Should not reach." while it logs a trial failed elsewhere
            raise
        log_line(f"{root_cause(error)}: {FAILED_ELSEWHERE}; going on")
        return 0
    return 1
