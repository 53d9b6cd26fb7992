"""What the study tests share: databases of their own on each storage backend, a micro teacher,
study specs with tiny trials, and worker processes."""

import json
import os
import shutil
import subprocess
import sys
import uuid
from pathlib import Path

import optuna
import pytest
import sqlalchemy
import torch

from swiftdiff.cli import main
from swiftdiff.study.storage import open_storage
from swiftdiff.teachers.build import build_teacher

SERVERS = {
    "postgresql": ("postgresql://postgres@127.0.0.1:5432/test", "postgresql://postgres{password}@127.0.0.1:5432/{name}"),
    "mariadb": ("mysql+pymysql://root@127.0.0.1:3306/test", "mysql+pymysql://root@127.0.0.1:3306/{name}"),
}
# PostgreSQL trusts local connections, so a password in its URL is accepted and ignored: enough to
# check that it never shows.
PASSWORD = "pw-never-shown-7"


@pytest.fixture
def storage_url(request, tmp_path):
    """A fresh database on the backend named by indirect parametrisation (default: SQLite), dropped
    afterwards. A server that is not running skips the test, except under CI, where it fails."""
    backend = getattr(request, "param", "sqlite")
    if backend == "sqlite":
        yield f"sqlite:///{tmp_path / 'study.db'}"
        return
    admin_url, template = SERVERS[backend]
    name = f"swiftdiff_test_{uuid.uuid4().hex[:12]}"
    try:
        engine = sqlalchemy.create_engine(admin_url, isolation_level="AUTOCOMMIT")
        with engine.connect() as connection:
            connection.execute(sqlalchemy.text(f"CREATE DATABASE {name}"))
    except (sqlalchemy.exc.OperationalError, ModuleNotFoundError) as error:
        if os.environ.get("CI"):
            raise  # CI has the servers: a missing one is a failure, not a skip
        pytest.skip(f"{backend} is not reachable here: {str(error).splitlines()[0]}")
    try:
        yield template.format(name=name, password=f":{PASSWORD}")
    finally:
        with engine.connect() as connection:
            force = " WITH (FORCE)" if backend == "postgresql" else ""  # a killed worker's connection may linger
            connection.execute(sqlalchemy.text(f"DROP DATABASE {name}{force}"))
        engine.dispose()


def write_spec(path: Path, data_folder: Path, /, **changes) -> Path:
    """A balance study of 6 one-epoch trials of two steps each; `changes` replace whole fields."""
    spec = {
        "name": "svc", "dataset": "h36m", "preset": "micro", "data": str(data_folder), "case": "balance",
        "search_space": {
            "lr": {"low": 1.0e-4, "high": 1.0e-2, "log": True},
            "num_layers": {"low": 1, "high": 3},
            "latent_dim": {"low": 16, "high": 48, "step": 16},
        },
        "training": {"epochs": 1, "batch_size": 16, "windows_per_epoch": 32},
        "timing": {"samples": 4, "runs": 2},
        "budget": {"trials": 6, "parallel": 2},
        "sampler": {"n_startup_trials": 2, "seed": 0},
        "heartbeat": {"interval": 2, "grace_period": 6, "max_retry": 2},
    } | changes  # fmt: skip
    path.write_text(json.dumps(spec))  # JSON is YAML
    return path


# Trials of about a second and a half here: long enough to be killed in the middle of one.
SLOW_TRAINING = {"epochs": 1, "batch_size": 16, "windows_per_epoch": 2400}


@pytest.fixture(scope="session")
def micro_home(tmp_path_factory, micro_data, micro_preset) -> Path:
    """A home folder holding the micro preset's cached teacher."""
    home = tmp_path_factory.mktemp("home")
    build_teacher(micro_preset, micro_data, home, device=torch.device("cpu"), progress=False)
    return home


@pytest.fixture
def home(tmp_path, micro_home) -> Path:
    """A home of the test's own (its logs and artifacts apart) holding the micro teacher."""
    shutil.copytree(micro_home / "teachers", tmp_path / "home" / "teachers")
    return tmp_path / "home"


@pytest.fixture
def micro_spec(tmp_path, micro_data):
    """write_spec on the micro dataset, into the test's folder: micro_spec(file_name, **changes)."""
    data = micro_data.sources[0].parent
    return lambda file_name="spec.yaml", **changes: write_spec(tmp_path / file_name, data, **changes)


def swiftdiff_process(*args: str, log: Path | None = None) -> subprocess.Popen:
    output = log.open("w") if log else subprocess.DEVNULL
    return subprocess.Popen(
        [sys.executable, "-m", "swiftdiff", *args], stdout=output, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL
    )


def load(url: str, name: str = "svc") -> optuna.Study:
    return optuna.load_study(study_name=name, storage=open_storage(url))


def cli(capsys, *args: str) -> tuple[int, str, str]:
    """A command run in this process (quicker than a new interpreter): exit code, stdout, stderr."""
    code = main(list(args))
    captured = capsys.readouterr()
    return code, captured.out, captured.err
