"""Progress where nobody watches a terminal: plain timestamped lines at a sane rate, not a bar's
refreshes; and an error that follows a bar starts on its own line."""

import io
import re
import subprocess
import sys

from tqdm import tqdm

from swiftdiff import progress as module
from swiftdiff.progress import ProgressLines, close_bars, progress_bar

LINE = re.compile(r"\d\d:\d\d:\d\d (.*)")


class Clock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def lines(err: str) -> list[str]:
    found = [LINE.fullmatch(line) for line in err.splitlines()]
    assert all(found), err
    return [match[1] for match in found]


def test_lines_come_at_most_every_half_minute_and_once_at_the_end(monkeypatch, capsys):
    clock = Clock()
    monkeypatch.setattr(module.time, "monotonic", clock)
    bar = ProgressLines(total=80, desc="stage 2", unit="epoch")
    for _ in range(40):  # 40 epochs of a second each: no line before 30 s have passed
        clock.now += 1.0
        bar.update()
        bar.set_postfix(loss="0.031")
    bar.close()
    bar.close()  # once
    assert lines(capsys.readouterr().err) == [
        "stage 2: 30/80 epoch, 30 s, about 50 s left, loss 0.031",
        "stage 2: stopped, 40/80 epoch, 40 s, loss 0.031",  # closed before its total
    ]


def test_a_line_at_each_step_for_steps_of_minutes(monkeypatch, capsys):
    clock = Clock()
    monkeypatch.setattr(module.time, "monotonic", clock)
    with ProgressLines(total=4, initial=1, desc="demo", unit="trial", each_step=True) as bar:
        for made in (0, 1, 0, 2):  # launch polls every second; a line only where trials finished
            clock.now += 60.0 if made else 1.0
            bar.update(made)
    assert lines(capsys.readouterr().err) == [
        "demo: 2/4 trial, 61 s, about 122 s left",
        "demo: 4/4 trial, 122 s",
        "demo: done, 4/4 trial, 122 s",
    ]


def test_iterating_counts_and_ends_with_done(capsys):
    assert list(ProgressLines(range(3), total=None, desc="read bvh", unit="clip")) == [0, 1, 2]
    assert lines(capsys.readouterr().err) == ["read bvh: done, 3/3 clip, 0 s"]


def test_a_bar_on_a_terminal_and_lines_elsewhere(monkeypatch):
    assert isinstance(progress_bar(total=2, desc="x"), ProgressLines)  # pytest's stderr is no terminal
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True, raising=False)
    live = progress_bar(total=2, desc="x", file=io.StringIO())
    assert isinstance(live, tqdm)
    close_bars()
    assert live.disable  # closed: what is printed next starts a line of its own
    assert isinstance(progress_bar(total=2, disable=True), tqdm)


def test_a_command_piped_to_a_file_writes_lines_not_refreshes(tmp_path):
    done = subprocess.run(
        [sys.executable, "-m", "swiftdiff", "data", "synth", "--out", str(tmp_path / "data")],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "\r" not in done.stderr
    assert lines(done.stderr)[-1].startswith("synth h36m: done, 21/21 seq, "), done.stderr
