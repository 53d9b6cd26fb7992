"""The arms of the search-gain benchmark: each changes only what its name says of the spec."""

import yaml

from benchmarks.search import DEMO, MOCAP, PRESET_SEEDS, arm_spec
from swiftdiff.study.spec import spec_from_dict
from swiftdiff.study.studies import smaller_neighbours

BASE = yaml.safe_load(DEMO.read_text())


def test_every_arm_is_a_valid_spec_with_its_seed():
    for arm in ("preset", "shipped", "no-preset", "random", "tpe", "before", "gp-pruned"):
        spec = spec_from_dict(arm_spec(BASE, arm, seed=3, trials=12))
        assert spec.sampler.seed == 3
        assert spec.budget.trials == (PRESET_SEEDS if arm == "preset" else 12)


def test_the_searching_arms_differ_from_the_shipped_spec_in_their_one_setting():
    shipped = arm_spec(BASE, "shipped", 0, 8)
    assert shipped["sampler"]["start_with_preset"] is True and shipped["search_space"] == BASE["search_space"]
    changed = {"no-preset": {"start_with_preset": False}, "random": {"type": "RandomSampler"},
               "tpe": {"type": "TPESampler"}, "gp-pruned": {"consider_pruned_trials": True}}  # fmt: skip
    for arm, setting in changed.items():
        assert arm_spec(BASE, arm, 0, 8) == {**shipped, "sampler": {**shipped["sampler"], **setting}}


def test_the_preset_arm_proposes_nothing_of_its_own():
    spec = arm_spec(BASE, "preset", 0, 8)
    assert spec["sampler"]["start_with_preset"] is False  # its five trials are enqueued by the benchmark
    assert spec["sampler"]["start_with_neighbours"] is False
    assert spec["search_space"] == BASE["search_space"] and spec.get("training") == BASE.get("training")
    # every seed to the end: a pruner would cut one seed of the one student for another's lead at a
    # rung, and the arm would buy rounds at a cut seed's price with no full-length mean to report
    assert "pruner" not in spec and "pruner" not in arm_spec(BASE, "preset", 0, 8, equal_compute=True)
    assert arm_spec(BASE, "neighbours", 0, 8)["pruner"] == BASE["pruner"]


def test_the_neighbours_arm_starts_with_the_presets_smaller_neighbours():
    """The tiny preset's 2 x 256 at lr 0.02: one layer fewer, and half as wide, both inside the space."""
    for path in (DEMO, MOCAP):
        spec = spec_from_dict(arm_spec(yaml.safe_load(path.read_text()), "neighbours", 0, 8))
        assert spec.sampler.start_with_preset and spec.sampler.start_with_neighbours  # the preset's own first
        assert smaller_neighbours(spec) == [{"lr": 0.02, "num_layers": 1, "latent_dim": 256},
                                            {"lr": 0.02, "num_layers": 2, "latent_dim": 128}]  # fmt: skip
    deep = {**BASE, "search_space": {**BASE["search_space"], "num_layers": {"low": 2, "high": 4}}}
    assert smaller_neighbours(spec_from_dict(deep)) == [{"lr": 0.02, "num_layers": 2, "latent_dim": 128}]
