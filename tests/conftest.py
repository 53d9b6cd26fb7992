import math
import os
from pathlib import Path

import numpy as np
import pytest


@pytest.fixture(scope="session", autouse=True)
def own_cache_folder(tmp_path_factory) -> Path:
    """The user's cache (exported ONNX graphs) stays untouched: each test process has its own."""
    folder = tmp_path_factory.mktemp("cache")
    os.environ["XDG_CACHE_HOME"] = str(folder)
    return folder


def write_h36m(path: Path, lengths: dict[str, dict[str, int]], seed: int = 0) -> Path:
    """A small DLow-format file: subject -> action -> frame count, random smooth-ish positions."""
    rng = np.random.default_rng(seed)
    content = {
        subject: {action: rng.normal(size=(frames, 32, 3)).astype(np.float32) for action, frames in actions.items()}
        for subject, actions in lengths.items()
    }
    np.savez_compressed(path, positions_3d=content)
    return path


def write_amass(folder: Path, train: int, test: int, seed: int = 0) -> Path:
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True, exist_ok=True)
    np.savez(folder / "data_3d_amass.npz", arr_0=rng.normal(size=(train, 150, 22, 3)).astype(np.float32))
    np.savez(folder / "data_3d_amass_test.npz", arr_0=rng.normal(size=(test, 150, 22, 3)).astype(np.float32))
    return folder


CMU_CLIPS = Path(__file__).parent / "data" / "cmu"  # two real CMU clips (see its README)


@pytest.fixture
def cmu_clips() -> Path:
    return CMU_CLIPS


@pytest.fixture
def small_h36m(tmp_path) -> Path:
    return write_h36m(
        tmp_path / "data_3d_h36m.npz",
        {
            "S1": {"Walking": 300, "Sitting": 200},
            "S5": {"Walking": 126},
            "S9": {"Walking": 200},
            "S11": {"Eating": 151},
        },
    )


@pytest.fixture(scope="session")
def synthetic_h36m(tmp_path_factory) -> Path:
    """The default synthetic dataset, generated once for the session."""
    from swiftdiff.data.synthetic import write_synthetic

    folder = tmp_path_factory.mktemp("synthetic")
    write_synthetic(folder, "h36m", seed=0)
    return folder


@pytest.fixture(scope="session")
def micro_data(tmp_path_factory):
    """A small synthetic H36M set whose sequences are long enough to hold out validation windows."""
    from swiftdiff.data import load_dataset
    from swiftdiff.data.synthetic import write_synthetic

    folder = tmp_path_factory.mktemp("micro")
    write_synthetic(folder, "h36m", seed=0, seconds=26, per_subject=1)
    return load_dataset("h36m", folder)


@pytest.fixture(scope="session")
def micro_preset():
    """The tiny preset shrunk to seconds: enough to exercise every stage, not to learn."""
    from swiftdiff.presets import MICRO

    return MICRO


# xdist gives each process the next file before it needs it: the third file here waits on the tiny
# chain's process until the chain ends, so it is one of seconds (a long one there sat for 13 minutes
# while the other process idled).
LONGEST_FIRST = (
    "tests/test_tiny_pipeline.py",
    "tests/study/test_workers_at_scale.py",
    "tests/test_dct.py",
    "tests/test_benchmarks.py",
)


def pytest_collection_modifyitems(items: list) -> None:
    """The longest files first, so that with several test processes none of them is left running
    alone at the end (the order within a file is kept)."""
    rank = {name: index for index, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(Path(item.path).relative_to(Path(__file__).parents[1]).as_posix(), len(rank)))


def finite_terms(terms) -> bool:
    """Whether every number of a student's TrialTerms is finite, the paired timing ratios included."""
    values = terms.as_dict().values()
    numbers = [number for value in values for number in (value if isinstance(value, (tuple, list)) else (value,))]
    return all(math.isfinite(number) for number in numbers)
