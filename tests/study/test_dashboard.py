"""optuna-dashboard in a real browser: Debian's headless Chromium driven by Playwright opens a
finished study, sees its note, its trials under the project's metric and attribute names, a
trial's note, and its checkpoint and prediction figure among its artifacts; through
`swiftdiff-study dashboard` and through the plain `optuna-dashboard` command on the same storage.
Each run keeps its screenshots in the test's temporary folder."""

import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from swiftdiff.cli import main
from tests.servers import wait_for
from tests.study.conftest import write_spec

pytestmark = pytest.mark.slow  # starts servers and drives a browser

CHROMIUM = "/usr/bin/chromium"


# .ci/run installs Chromium while the tests run, and names the file the install writes its exit
# status to when it ends.
INSTALLING = "SWIFTDIFF_BROWSER_INSTALL_STATUS"


def wait_for_the_install(status: Path, minutes: float = 10) -> None:
    deadline = time.monotonic() + minutes * 60
    while not status.exists() and time.monotonic() < deadline:
        time.sleep(1)


@pytest.fixture(scope="module")
def browser():
    playwright_api = pytest.importorskip("playwright.sync_api")
    if not Path(CHROMIUM).is_file() and os.environ.get(INSTALLING):
        wait_for_the_install(Path(os.environ[INSTALLING]))
    if not Path(CHROMIUM).is_file():
        if os.environ.get("CI"):
            raise AssertionError(f"{CHROMIUM} is missing: .ci/run installs Debian's chromium package")
        pytest.skip(f"{CHROMIUM} is not installed here")
    with playwright_api.sync_playwright() as playwright:
        # --no-sandbox: CI runs as root, where Chromium's sandbox refuses to start.
        chromium = playwright.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        yield chromium
        chromium.close()


@pytest.fixture(scope="module")
def finished_study(tmp_path_factory, micro_data, micro_home):
    root = tmp_path_factory.mktemp("dashboard")
    home = root / "home"
    shutil.copytree(micro_home / "teachers", home / "teachers")
    spec = write_spec(root / "spec.yaml", micro_data.sources[0].parent, budget={"trials": 3, "parallel": 1})
    url = f"sqlite:///{root / 'study.db'}"
    common = ["--storage", url, "--home", str(home)]
    assert main(["create", "--spec", str(spec), "--no-build", "--quiet", *common]) == 0
    assert main(["worker", "--study", "svc", "--device", "cpu", *common]) == 0
    return url, home


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def serving(port: int) -> bool:
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/meta", timeout=1) as response:
            return response.status == 200
    except OSError:
        return False


def dashboard_command(kind: str, url: str, home: Path, port: int) -> list[str]:
    if kind == "swiftdiff-study dashboard":
        return [sys.executable, "-m", "swiftdiff", "dashboard", "--storage", url, "--home", str(home),
                "--port", str(port)]  # fmt: skip
    plain = Path(sys.executable).with_name("optuna-dashboard")
    return [str(plain), url, "--artifact-dir", str(home / "artifacts"), "--host", "127.0.0.1", "--port", str(port)]


@pytest.mark.parametrize("kind", ["swiftdiff-study dashboard", "optuna-dashboard"])
def test_a_browser_sees_trials_metrics_and_artifacts(kind, browser, finished_study, tmp_path):
    url, home = finished_study
    port = free_port()
    server = subprocess.Popen(
        dashboard_command(kind, url, home, port), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        stdin=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        wait_for(lambda: serving(port) or server.poll() is not None, 60, f"{kind} to serve on port {port}")
        assert server.poll() is None, f"{kind} exited with {server.returncode}"
        page = browser.new_page(viewport={"width": 1280, "height": 900})
        page.goto(f"http://127.0.0.1:{port}/dashboard")
        page.get_by_text("svc").first.click()  # the study card on the home page
        page.get_by_text("balance").first.wait_for(timeout=20_000)  # the study's metric name, on its history
        page.screenshot(path=tmp_path / "study.png", full_page=True)
        study_page = page.url.rstrip("/")
        page.goto(study_page + "/note")
        page.get_by_text("study svc: 3 complete").wait_for(timeout=20_000)  # the study's note: its run summary
        page.goto(study_page + "/trials")
        page.get_by_text("trial-0.pt").wait_for(timeout=20_000)  # the first trial's checkpoint, an artifact
        page.get_by_text("trial-0-predictions.png").wait_for(timeout=20_000)  # and its figure, an image
        page.get_by_text("Trial 0: ").first.wait_for(timeout=20_000)  # its note, a Markdown heading
        text = page.inner_text("body")
        assert "proposed by" in text and "epochs trained" in text  # the note's story
        assert "3 Trials" in text and "Complete" in text
        for attribute in ("ratio_err", "ratio_acc", "ratio_inf", "ade_b", "proposed_by"):
            assert attribute in text, attribute
        page.screenshot(path=tmp_path / "trials.png", full_page=True)
        page.close()
        assert (tmp_path / "study.png").stat().st_size > 10_000 and (tmp_path / "trials.png").stat().st_size > 10_000
    finally:
        server.terminate()
        server.wait(timeout=30)

