"""Sampler seeding: workers loading one study with one spec must not draw the same random start."""

import json

import optuna

from swiftdiff.study.sampling import make_sampler, trial_seed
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
