"""Sampler seeding: workers loading one study with one spec must not draw the same random start."""

import json

import optuna
from optuna.trial import TrialState

from swiftdiff.records import Origin, question
from swiftdiff.study.sampling import PrunedAsComplete, drawn_at_random, make_pruner, make_sampler, trial_seed
from swiftdiff.study.spec import parse_spec, spec_from_dict
from tests.study.conftest import cli, load, write_spec


def spec_with(tmp_path, sampler_type: str):
    raw = json.loads(write_spec(tmp_path / "spec.yaml", tmp_path).read_text())
    return parse_spec(raw | {"sampler": {"type": sampler_type, "n_startup_trials": 3, "seed": 7}})


def draws(tmp_path, sampler_type: str) -> list[float]:
    """Two workers (two samplers from the same spec) each asking for a trial at the same time."""
    storage = optuna.storages.InMemoryStorage()
    spec = spec_with(tmp_path, sampler_type)
    workers = [optuna.create_study(storage=storage, study_name="s", sampler=make_sampler(spec))]
    workers.append(optuna.load_study(storage=storage, study_name="s", sampler=make_sampler(spec)))
    trials = [worker.ask() for worker in workers]
    return [trial.suggest_float("lr", 1e-4, 1e-2, log=True) for trial in trials]


def test_parallel_workers_draw_different_starts_and_the_same_ones_again(tmp_path):
    for sampler_type in ("GPSampler", "TPESampler", "RandomSampler"):
        first = draws(tmp_path, sampler_type)
        assert first[0] != first[1], sampler_type  # trials 0 and 1 each draw their own
        assert draws(tmp_path, sampler_type) == first, sampler_type  # a rerun draws the same


def test_study_seeds_give_independent_streams():
    streams = {seed: [trial_seed(seed, number) for number in range(20)] for seed in range(3)}
    assert len({value for stream in streams.values() for value in stream}) == 60  # no seed replays another
    assert trial_seed(0, 5) == 161328693  # numpy's SeedSequence([0, 5]): a study's seeds outlive upgrades


def test_the_first_trial_can_be_the_presets_own(micro_spec, home, tmp_path, capsys):
    url = f"sqlite:///{tmp_path / 'study.db'}"
    spec = micro_spec(sampler={"n_startup_trials": 2, "start_with_preset": True})
    assert cli(capsys, "create", "--spec", str(spec), "--no-build", "--storage", url, "--home", str(home))[0] == 0
    (waiting,) = load(url).trials
    # the micro preset's student (1 x 16) and stage-2 learning rate, waiting for the first worker
    assert waiting.state == optuna.trial.TrialState.WAITING
    assert waiting.system_attrs["fixed_params"] == {"lr": 1e-3, "num_layers": 1, "latent_dim": 16}
    assert waiting.user_attrs["proposed_by"] == "the micro preset's own"


def test_the_presets_smaller_neighbours_follow_it(micro_spec, home, tmp_path, capsys, monkeypatch):
    from swiftdiff.study import studies

    url = f"sqlite:///{tmp_path / 'study.db'}"
    spec = micro_spec(sampler={"n_startup_trials": 2, "start_with_preset": True, "start_with_neighbours": True})
    micro = spec_from_dict(json.loads(spec.read_text()))
    assert studies.smaller_neighbours(micro) == []  # 1 x 16: no layer fewer, and half as wide rounds back to 16
    neighbour = {"lr": 1e-3, "num_layers": 2, "latent_dim": 32}
    monkeypatch.setattr(studies, "smaller_neighbours", lambda given: [neighbour] if given.preset == "micro" else [])
    assert cli(capsys, "create", "--spec", str(spec), "--no-build", "--storage", url, "--home", str(home))[0] == 0
    preset, after = load(url).trials  # both waiting for the first workers, in this order
    assert preset.user_attrs["proposed_by"] == "the micro preset's own"
    assert after.system_attrs["fixed_params"] == neighbour and after.user_attrs["proposed_by"] == studies.NEIGHBOUR


def pruned_study(sampler: optuna.samplers.BaseSampler) -> optuna.Study:
    """Three trials pruned at their rungs (none completed), one pruned before its first rung and one
    whose last rung was not finite."""
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    for lr, rungs in ((1e-3, {8: 0.9, 48: 0.7}), (3e-3, {8: 0.8}), (5e-3, {8: 1.2, 16: 1.1, 48: 1.0}), (7e-3, {}),
                      (9e-3, {8: 2.0, 16: float("inf")})):
        study.enqueue_trial({"lr": lr})
        trial = study.ask({"lr": optuna.distributions.FloatDistribution(1e-4, 1e-2, log=True)})
        for step, value in rungs.items():
            trial.report(value, step)
        study.tell(trial, state=optuna.trial.TrialState.PRUNED)
    study.sampler = sampler
    return study


def test_the_gp_counts_pruned_trials_at_their_last_rung_where_the_spec_asks(tmp_path):
    shown = PrunedAsComplete(pruned_study(optuna.samplers.RandomSampler()))
    complete = shown.get_trials(states=(TrialState.COMPLETE,))
    assert [(t.number, t.value, t.params["lr"]) for t in complete] == [(0, 0.7, 1e-3), (1, 0.8, 3e-3), (2, 1.0, 5e-3)]
    assert {t.state for t in complete} == {TrialState.COMPLETE}
    assert [t.number for t in shown.get_trials(states=(TrialState.PRUNED,))] == [3, 4]  # no rung, no finite rung
    assert not shown._study.get_trials(states=(TrialState.COMPLETE,))  # the study itself is left as it was

    def proposed(consider: bool) -> dict:
        spec = parse_spec(json.loads(write_spec(tmp_path / "spec.yaml", tmp_path).read_text())
                          | {"sampler": {"n_startup_trials": 3, "consider_pruned_trials": consider}})  # fmt: skip
        trial = pruned_study(make_sampler(spec)).ask()
        trial.suggest_float("lr", 1e-4, 1e-2, log=True)
        return trial.relative_params

    assert "lr" in proposed(True)  # three pruned trials with rungs: the GP's start is over
    assert proposed(False) == {}  # none completed: still the random start


def test_the_pruner_never_cuts_the_presets_own_trial_and_judges_the_others_against_it(tmp_path):
    """Successive halving at epoch 3, the best half going on. A smaller student on another worker
    reaches the rung first (0.5: promoted, the first there); the preset's trial comes second and
    worse (0.9), where it would be cut, and goes on; a third trial between the two (0.7), judged
    against both, is cut. Hyperband stays a HyperbandPruner, so the samplers still model each
    bracket apart."""
    raw = json.loads(write_spec(tmp_path / "spec.yaml", tmp_path).read_text())
    pruner = {"type": "SuccessiveHalvingPruner", "min_resource": 3, "reduction_factor": 2}
    study = optuna.create_study(pruner=make_pruner(parse_spec(raw | {"training": {"epochs": 20}, "pruner": pruner})))
    study.enqueue_trial({"lr": 0.02}, user_attrs=question(Origin.PRESET, "the tiny preset's own"))
    preset, smaller, third = study.ask(), study.ask(), study.ask()
    assert preset.user_attrs["origin"] == Origin.PRESET.value and "origin" not in smaller.user_attrs
    decisions = []
    for trial, value in ((smaller, 0.5), (preset, 0.9), (third, 0.7)):
        trial.report(value, step=3)
        decisions.append(trial.should_prune())
    assert decisions == [False, False, True]
    assert study.trials[0].system_attrs["completed_rung_0"] == 0.9  # the preset's rung value, recorded
    hyperband = {"type": "HyperbandPruner", "min_resource": 3, "max_resource": 20, "reduction_factor": 3}
    made = make_pruner(parse_spec(raw | {"training": {"epochs": 20}, "pruner": hyperband}))
    assert isinstance(made, optuna.pruners.HyperbandPruner)


def test_the_random_start_is_told_apart_from_the_samplers_own_proposals(tmp_path):
    # n_startup_trials 3: the GP fits once 3 trials completed, TPE once 3 completed or pruned (its
    # start ends at trial 2 here, with trial 1 pruned); random search never proposes together
    space = {"lr": optuna.distributions.FloatDistribution(1e-4, 1e-2, log=True),
             "num_layers": optuna.distributions.IntDistribution(1, 4)}  # fmt: skip
    fates = [TrialState.COMPLETE, TrialState.PRUNED, TrialState.COMPLETE, TrialState.COMPLETE, TrialState.COMPLETE]
    expected = {"GPSampler": [True, True, True, True, False], "TPESampler": [True, True, True, False, False],
                "RandomSampler": [False] * 5}  # fmt: skip
    for sampler_type, starts in expected.items():
        study = optuna.create_study(sampler=make_sampler(spec_with(tmp_path, sampler_type)))
        labels = []
        for number, fate in enumerate(fates):
            trial = study.ask(space)
            labels.append(drawn_at_random(sampler_type, trial))
            if fate == TrialState.PRUNED:
                trial.report(1.0, 8)
                study.tell(trial, state=fate)
            else:
                study.tell(trial, float(number))
        assert labels == starts, sampler_type
