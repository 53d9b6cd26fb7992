"""The README's examples run as written on a fresh clone: the Python one against the files the demo
leaves (its exported student stood in for by the bundled one-step teacher, a predictor of the same
kind), the shell commands of the quick start against the parser."""

import re
import shlex
import shutil
from pathlib import Path

import numpy as np

from swiftdiff.cli import PROG, build_parser
from swiftdiff.data.synthetic import write_synthetic
from swiftdiff.teachers.entry import BUNDLED_TEACHERS

README = Path(__file__).parents[1] / "README.md"
DOCS = Path(__file__).parents[1] / "docs"


def blocks(language: str) -> list[str]:
    return re.findall(rf"```{language}\n(.*?)```", README.read_text(), flags=re.S)


def test_the_python_example_runs_on_what_the_demo_leaves(tmp_path, monkeypatch):
    (example,) = blocks("python")
    monkeypatch.chdir(tmp_path)
    write_synthetic(tmp_path / "storage" / "data" / "synthetic", "h36m")  # what the demo generates there
    shutil.copy(next(BUNDLED_TEACHERS.glob("*/one_step.pt")), tmp_path / "best.pt")
    names: dict = {}
    exec(compile(example, str(README), "exec"), names)
    assert names["history"].shape == (25, 32, 3)
    assert names["futures"].shape == (10, 100, 32, 3) and np.isfinite(names["futures"]).all()


def test_every_swiftdiff_study_command_in_the_readme_parses():
    commands = [line.split("#")[0].strip() for block in blocks("bash") for line in block.splitlines()]
    calls = [shlex.split(command)[1:] for command in commands if command.startswith(f"{PROG} ")]
    assert len(calls) >= 5, calls
    for arguments in calls:
        build_parser().parse_args(arguments)  # refuses (and fails the test) an unknown command or option


def test_every_example_command_in_docs_parses():
    """The commands of docs/'s code blocks as written, one to a line (usage lines, with their
    brackets, alternatives and ellipses, are docs/cli.md's, held by tests/test_cli.py)."""
    calls = []
    for doc in sorted(DOCS.glob("*.md")):
        for block in re.findall(r"```\w*\n(.*?)```", doc.read_text(), flags=re.S):
            for line in block.splitlines():
                command = line.split(" #")[0].strip()
                if command.startswith(f"{PROG} ") and not re.search(r"[\[|]|\.\.\.|\\$", command):
                    calls.append((doc.name, shlex.split(command)[1:]))
    assert len(calls) >= 10, calls
    for _, arguments in calls:
        build_parser().parse_args(arguments)  # refuses (and fails the test) an unknown command or option
