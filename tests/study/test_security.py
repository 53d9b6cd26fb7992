"""What must never leak or run: a database password in output, logs, the study's attributes or a
worker's command line; the dashboard listening beyond this machine unless told to."""

import json
import shlex
import socket
from pathlib import Path

import optuna
import pytest

from swiftdiff.cli import build_parser
from swiftdiff.cli.study import run_launch
from swiftdiff.locations import STORAGE_ENV
from swiftdiff.study.launch import worker_command
from tests.servers import wait_for
from tests.study.conftest import PASSWORD, cli, load, swiftdiff_process
from tests.study.test_bad_input import assert_one_line_error


@pytest.mark.slow  # launches a worker
@pytest.mark.parametrize("storage_url", ["postgresql"], indirect=True)
def test_the_password_never_shows(storage_url, micro_spec, home, tmp_path, capsys):
    assert PASSWORD in storage_url
    common = ["--storage", storage_url, "--home", str(home)]
    spec = micro_spec(budget={"trials": 2, "parallel": 1})
    shown = []
    for args in (
        ["create", "--spec", str(spec), "--no-build", "--quiet", *common],
        ["launch", "--study", "svc", "-n", "1", "--quiet", *common],
        ["status", "--study", "svc", "--storage", storage_url],
        ["status", "--study", "svc", "--storage", storage_url, "--json"],
        ["best", "--study", "svc", "--storage", storage_url, "--format", "json"],
        ["export", "--study", "svc", "--out", str(tmp_path / "best.pt"), *common],
        ["status", "--study", "nope", "--storage", storage_url],
    ):
        _, out, error = cli(capsys, *args)
        shown.append(out + error)
    assert "***" in "".join(shown)  # the URL is shown, masked
    study = load(storage_url)
    shown.append(json.dumps([study.user_attrs, study._storage.get_study_system_attrs(study._study_id)], default=str))
    for trial in study.trials:
        shown.append(json.dumps([trial.user_attrs, trial.system_attrs], default=str))
    shown += [path.read_text() for path in (home / "logs").rglob("*.log")]
    assert len(study.get_trials(states=(optuna.trial.TrialState.COMPLETE,))) == 2
    assert not [text for text in shown if PASSWORD in text]


def test_a_workers_url_travels_in_its_environment(tmp_path):
    url = f"postgresql://user:{PASSWORD}@db.example/studies"
    command, env = worker_command("svc", url, device="cpu", threads=1, home=tmp_path)
    assert PASSWORD not in " ".join(command) and env[STORAGE_ENV] == url


def listening_addresses(port: int) -> set[str]:
    """The IPv4 addresses a socket of this machine listens on at `port` (Linux's /proc/net/tcp)."""
    found = set()
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        local, state = line.split()[1], line.split()[3]
        address, local_port = local.split(":")
        if state == "0A" and int(local_port, 16) == port:  # 0A: LISTEN
            found.add(socket.inet_ntoa(bytes.fromhex(address)[::-1]))
    return found


@pytest.mark.slow  # starts the dashboard's server
def test_the_dashboard_listens_on_loopback_only_by_default(tmp_path):
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    url = f"sqlite:///{tmp_path / 'study.db'}"
    server = swiftdiff_process("dashboard", "--storage", url, "--home", str(tmp_path / "home"), "--port", str(port),
                               log=tmp_path / "dashboard.log")  # fmt: skip
    try:
        addresses = wait_for(lambda: listening_addresses(port), 60, "the dashboard to listen")
    finally:
        server.terminate()
        server.wait(timeout=30)
    assert addresses == {"127.0.0.1"}, (tmp_path / "dashboard.log").read_text()[-1000:]


def test_the_next_hint_is_a_command_to_paste(micro_spec, home, tmp_path, capsys):
    url = f"sqlite:///{tmp_path / 'study.db'}"
    code, out, _ = cli(capsys, "create", "--spec", str(micro_spec()), "--no-build", "--quiet", "--storage", url,
                       "--home", str(home))  # fmt: skip
    (hint,) = [line.removeprefix("next: ") for line in out.splitlines() if line.startswith("next: ")]
    program, *arguments = shlex.split(hint)
    args = build_parser().parse_args(arguments)  # pasted as printed, it launches the study just made
    assert code == 0 and program == "swiftdiff-study" and args.action == run_launch, hint
    assert (args.study, args.n, args.storage, args.home) == ("svc", 2, url, home), hint


def test_a_study_name_that_is_no_folder_name_is_refused(micro_spec, home, tmp_path, capsys):
    """A study's name names its log folder: a slash or a leading dot would put the logs elsewhere."""
    url = f"sqlite:///{tmp_path / 'study.db'}"
    create = ["create", "--spec", str(micro_spec()), "--no-build", "--quiet", "--storage", url, "--home", str(home)]
    for name in ("bad name/x", "../up", ".hidden"):
        assert_one_line_error(capsys, [*create, "--study", name], f"study name {name!r}")
    assert not (tmp_path / "study.db").exists()
