"""The study's sampler and pruner as Optuna objects, made from its spec: the GP (or the TPE and
random baselines) seeded per trial, the GP shown pruned trials where the spec asks, the realtime
case's latency constraint, the pruner the spec names."""

import copy
import math
import warnings
from collections.abc import Callable, Container

import numpy as np
import optuna
from optuna.trial import FrozenTrial, TrialState

from swiftdiff.records import read_trial
from swiftdiff.study.spec import StudySpec


def trial_seed(seed: int, number: int) -> int:
    """A seed of its own for each (study seed, trial number): independent streams, so seed 1 is
    not seed 0 shifted by one trial."""
    return int(np.random.SeedSequence([seed, number]).generate_state(1)[0])


class TrialSeededSampler(optuna.samplers.BaseSampler):
    """A sampler made afresh for each trial, seeded by the spec's seed and the trial's number.

    Every worker process loads the study with the same spec, so samplers seeded once per process
    would draw the same random start in every worker: with 5 workers the first 5 trials would
    share their parameters. Seeding by trial number gives each trial its own draw, and the same
    one again when a study is rerun.
    """

    def __init__(self, make: Callable[[int], optuna.samplers.BaseSampler], seed: int) -> None:
        self._make, self._seed = make, seed
        self._sampler = make(seed)

    def before_trial(self, study: optuna.Study, trial: FrozenTrial) -> None:
        self._sampler = self._make(trial_seed(self._seed, trial.number))
        self._sampler.before_trial(study, trial)

    def infer_relative_search_space(self, study: optuna.Study, trial: FrozenTrial) -> dict:
        return self._sampler.infer_relative_search_space(study, trial)

    def sample_relative(self, study: optuna.Study, trial: FrozenTrial, search_space: dict) -> dict:
        return self._sampler.sample_relative(study, trial, search_space)

    def sample_independent(self, study: optuna.Study, trial: FrozenTrial, name: str, distribution) -> object:
        return self._sampler.sample_independent(study, trial, name, distribution)

    def after_trial(self, study: optuna.Study, trial: FrozenTrial, state: TrialState, values) -> None:
        self._sampler.after_trial(study, trial, state, values)

    def reseed_rng(self) -> None:
        self._sampler.reseed_rng()


def _shown(trial: FrozenTrial) -> FrozenTrial:
    """A pruned trial with a finite value at its last rung as a completed one of that value."""
    if trial.state != TrialState.PRUNED or not trial.intermediate_values:
        return trial
    last = trial.intermediate_values[max(trial.intermediate_values)]
    if not math.isfinite(last):
        return trial
    shown = copy.copy(trial)
    shown.state, shown.value = TrialState.COMPLETE, last
    return shown


class PrunedAsComplete:
    """The study as a sampler that fits on completed trials only (Optuna's GPSampler) sees it
    when pruned trials count: each pruned trial a completed one valued at its last rung, the
    convention of Optuna's `CmaEsSampler(consider_pruned_trials=True)`. Under successive halving
    most trials of a short study are pruned, and without them the GP never leaves its random
    start (a bandai1 study of 8 trials: 6 pruned at epoch 48, 2 completed, n_startup_trials 3).
    A rung's value is mostly above the full-length value the trial would have reached (its
    training had epochs to go), so a pruned trial reads no better than it was."""

    def __init__(self, study: optuna.Study) -> None:
        self._study = study

    def __getattr__(self, name: str) -> object:
        return getattr(self._study, name)

    def _get_trials(
        self, deepcopy: bool = True, states: Container[TrialState] | None = None, use_cache: bool = False
    ) -> list[FrozenTrial]:
        trials = self._study._get_trials(deepcopy=deepcopy, use_cache=use_cache)
        shown = [_shown(trial) for trial in trials]
        return shown if states is None else [trial for trial in shown if trial.state in states]

    def get_trials(self, deepcopy: bool = True, states: Container[TrialState] | None = None) -> list[FrozenTrial]:
        return self._get_trials(deepcopy=deepcopy, states=states)


class PrunedAwareGPSampler(optuna.samplers.GPSampler):
    """Optuna's GPSampler proposing from the study with its pruned trials counted (PrunedAsComplete)."""

    def infer_relative_search_space(self, study: optuna.Study, trial: FrozenTrial) -> dict:
        return super().infer_relative_search_space(PrunedAsComplete(study), trial)

    def sample_relative(self, study: optuna.Study, trial: FrozenTrial, search_space: dict) -> dict:
        return super().sample_relative(PrunedAsComplete(study), trial, search_space)

    def sample_independent(self, study: optuna.Study, trial: FrozenTrial, name: str, distribution) -> object:
        return super().sample_independent(PrunedAsComplete(study), trial, name, distribution)


def latency_constraint(budget_ms: float) -> Callable[[FrozenTrial], tuple[float]]:
    """The realtime case's constraint (<= 0: met): the trial's measured latency minus the budget.
    Every trial that completes has it: it is measured before training."""

    def constraint(trial: FrozenTrial) -> tuple[float]:
        return (read_trial(trial).latency.latency_ms - budget_ms,)

    return constraint


def make_sampler(spec: StudySpec) -> optuna.samplers.BaseSampler:
    """Optuna's GPSampler (ARD Matern 5/2; log-EI, or for two objectives log-EHVI, each in its
    q-batch form over the running trials; for the realtime case log-EI plus the log probability
    of meeting the deadline), or for comparison TPE or random search with the same number of
    startup trials; seeded per trial. `consider_pruned_trials` shows the GP the pruned trials
    (PrunedAsComplete); TPE (multivariate, as in BOHB) always counts them, random search none.

    The constraint goes in as `constraints_func`, which Optuna 5 deprecates for
    `Trial.set_constraint`: the list it writes is what optuna-dashboard 0.21 shows, and the new
    per-key form it does not."""
    sampler = spec.sampler
    startup = sampler.n_startup_trials
    constraints = latency_constraint(spec.realtime.budget_ms) if spec.case == "realtime" else None
    if sampler.type == "TPESampler":
        return TrialSeededSampler(lambda seed: _multivariate_tpe(constraints, seed, startup), sampler.seed)
    if sampler.type == "RandomSampler":
        return TrialSeededSampler(lambda seed: optuna.samplers.RandomSampler(seed=seed), sampler.seed)
    gp = PrunedAwareGPSampler if sampler.consider_pruned_trials else optuna.samplers.GPSampler
    return TrialSeededSampler(
        lambda seed: _constrained(
            gp, constraints, seed=seed, n_startup_trials=startup,
            deterministic_objective=sampler.deterministic_objective,
        ),
        sampler.seed,
    )


def _multivariate_tpe(constraints: Callable | None, seed: int, startup: int) -> optuna.samplers.TPESampler:
    """TPE as BOHB uses it: one density over the parameters together (its Parzen estimator over
    lr x layers x width), not one per parameter, so a good lr at one width is not taken for a good
    lr at every width."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)  # `multivariate`, since Optuna 2.2
        return _constrained(
            optuna.samplers.TPESampler, constraints, seed=seed, n_startup_trials=startup, constant_liar=True,
            multivariate=True,
        )


def drawn_at_random(sampler_type: str, trial: optuna.Trial) -> bool:
    """Whether the GP's or TPE's proposal for `trial` was its random start: both propose all the
    parameters together (sample_relative) once they have enough trials to fit, and draw each one
    independently at random before (the GP counts completed trials, TPE pruned ones too)."""
    return sampler_type in ("GPSampler", "TPESampler") and not trial.relative_params


def _constrained(sampler: type, constraints: Callable | None, **settings: object) -> optuna.samplers.BaseSampler:
    if constraints is None:
        return sampler(**settings)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)  # constraints_func's deprecation (see make_sampler)
        return sampler(constraints_func=constraints, **settings)


def make_pruner(spec: StudySpec) -> optuna.pruners.BasePruner:
    if spec.pruner is None:
        return optuna.pruners.NopPruner()
    kind = getattr(optuna.pruners, str(spec.pruner["type"]))  # checked when the spec was read (spec.check_pruner)
    return _sparing_the_preset(kind)(**spec.pruner_settings)


def _sparing_the_preset(kind: type[optuna.pruners.BasePruner]) -> type[optuna.pruners.BasePruner]:
    """The spec's pruner class, except that it never cuts the preset's own trial: that trial is
    the baseline every other is set beside (`versus_preset`, `best`, `report`). Successive halving
    promotes the first trial to reach a rung, but the preset's is not always first there: a
    smaller student started beside it on another worker gets there sooner, and on bandai1 one
    outranked it at the rung and the preset's trial was cut. Its rung values are still recorded, so
    the others are judged against it. A subclass, not a wrapper: the samplers recognise
    HyperbandPruner by its class, to model each of its brackets apart."""

    class SparingThePreset(kind):
        def prune(self, study: optuna.Study, trial: FrozenTrial) -> bool:
            return super().prune(study, trial) and not read_trial(trial).is_preset

    return SparingThePreset
