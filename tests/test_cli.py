"""The CLI end to end, as a user runs it: in this process (a new interpreter costs two to three
core-seconds of imports a command), and through the installed entry point where the process itself
is what is tested."""

import argparse
import gc
import io
import json
import logging
import re
import subprocess
import sys
import warnings
from contextlib import ExitStack, redirect_stderr, redirect_stdout
from pathlib import Path

import numpy as np
import optuna
import pytest
import torch

from swiftdiff.cli import PROG, build_parser, main


def run(*args: str) -> subprocess.CompletedProcess:
    """`swiftdiff-study ARGS` in this process: its exit code and what it printed, with everything a
    new interpreter would print there too (argparse's exits, Python warnings, Optuna's log lines), so
    a check for one line of error is as strict as it is on a terminal. The process-wide settings a
    command may change (torch's thread count) are put back."""
    out, err = io.StringIO(), io.StringIO()
    threads = torch.get_num_threads()
    optuna.logging.get_verbosity()  # Optuna's handler made now, on the real stderr, not on ours
    with warnings.catch_warnings():  # earlier tests' garbage is collected now, not inside the command
        warnings.simplefilter("ignore", ResourceWarning)
        gc.collect()
    with ExitStack() as stack:
        caught = stack.enter_context(warnings.catch_warnings(record=True))
        warnings.simplefilter("default")  # what an interpreter shows: each warning once a place,
        warnings.simplefilter("ignore", ResourceWarning)  # but no ResourceWarning (Python's default)
        stack.enter_context(redirect_stdout(out))
        stack.enter_context(redirect_stderr(err))
        for handler in logging.getLogger("optuna").handlers:
            if isinstance(handler, logging.StreamHandler):
                stack.callback(handler.setStream, handler.stream)
                handler.setStream(err)
        try:
            code = main(list(args))
        except SystemExit as stopped:  # argparse's --help and usage errors
            code = stopped.code if isinstance(stopped.code, int) else 0 if stopped.code is None else 1
        finally:
            torch.set_num_threads(threads)
    shown = "".join(warnings.formatwarning(w.message, w.category, w.filename, w.lineno) for w in caught)
    return subprocess.CompletedProcess([PROG, *args], code, out.getvalue(), err.getvalue() + shown)


def run_process(*args: str) -> subprocess.CompletedProcess:
    """`python -m swiftdiff ARGS` in an interpreter of its own."""
    return subprocess.run([sys.executable, "-m", "swiftdiff", *args], capture_output=True, text=True, timeout=120)


def assert_user_error(result: subprocess.CompletedProcess, *fragments: str) -> None:
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.stderr, result.stderr
    for fragment in fragments:
        assert fragment in lines[0]


COMMANDS = ("data", "teacher", "evaluate", "distill", "predict", "create", "worker", "launch", "status", "best",
            "export", "dashboard", "report", "demo", "plot")  # fmt: skip


def test_help_lists_every_command_with_its_summary():
    result = run_process("--help")  # the entry point itself, in an interpreter of its own
    assert result.returncode == 0 and result.stdout.startswith("usage: swiftdiff-study")
    section = result.stdout.split("commands:", 1)[1].splitlines()
    listed = [line.split()[0] for line in section if line.startswith("    ") and not line.startswith("     ")]
    assert listed == list(COMMANDS)
    for command, summary in (("distill", "stage 2: train one SwiftDiff MLP"), ("launch", "start N workers")):
        line = next(line for line in result.stdout.splitlines() if line.strip().startswith(command))
        assert summary in line



def test_every_option_of_every_command_says_what_it_does():
    """Each option of each runnable command has help text of its own."""
    undocumented = []
    for path, parser in leaf_parsers(build_parser()):
        for action in parser._actions:
            if action.option_strings and action.help in (None, "", argparse.SUPPRESS):
                undocumented.append(f"{' '.join(path)} {action.option_strings[0]}")
    assert not undocumented, undocumented


def test_synth_writes_a_dataset_and_summarises_it(tmp_path):
    result = run("data", "synth", "--out", str(tmp_path), "--seed", "1", "--seconds", "8", "--sequences", "1")
    assert result.returncode == 0, result.stderr
    assert (tmp_path / "data_3d_h36m.npz").is_file()
    assert "test" in result.stdout and "windows" in result.stdout and "multimodal" in result.stdout
    info = run("data", "info", str(tmp_path), "--json")
    assert info.returncode == 0 and '"dataset": "h36m"' in info.stdout


def test_synth_amass(tmp_path):
    result = run("data", "synth", "--out", str(tmp_path), "--format", "amass", "--seconds", "6", "--sequences", "1")
    assert result.returncode == 0, result.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data_3d_amass.npz", "data_3d_amass_test.npz"]


def assert_one_line_error(capsys, args: list[str], *fragments: str) -> None:
    """The command run in this process: exit code 2 and one line naming what is wrong."""
    code = main(args)
    lines = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(lines) == 1, lines
    for fragment in fragments:
        assert fragment in lines[0]


def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    assert_one_line_error(capsys, ["data", "info", str(tmp_path / "missing")], "not found", "missing")
    wrong = tmp_path / "wrong.npz"
    np.savez(wrong, positions_3d={"S1": {"Walking": np.zeros((300, 17, 3))}})
    assert_one_line_error(capsys, ["data", "info", str(wrong)], str(wrong), "expected (frames, 32, 3)")
    assert_one_line_error(capsys, ["data", "synth", "--out", str(tmp_path / "o"), "--seconds", "0.5"], "126 frames")
    assert not (tmp_path / "o").exists()
    # argparse's own refusals are one line too, with where the command's help is
    assert_one_line_error(capsys, ["data", "synth"], "the following arguments are required: --out",
                          "(see swiftdiff-study data synth --help)")  # fmt: skip
    assert_one_line_error(capsys, ["data", "synth", "--out", str(tmp_path / "o"), "--seed", "-1"],
                          "argument --seed: must be a whole number of at least 0, got -1")  # fmt: skip
    assert not (tmp_path / "o").exists()


SHARED_OPTIONS = {"-h", "--help", "--storage", "--home", "--device", "--quiet"}  # described once, above the block


def leaf_parsers(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()):
    """(command words, parser) of every runnable command."""
    subcommands = [action for action in parser._actions if isinstance(action, argparse._SubParsersAction)]
    if not subcommands:
        yield path, parser
        return
    for name, subparser in subcommands[0].choices.items():
        yield from leaf_parsers(subparser, (*path, name))


def leaf_commands(parser: argparse.ArgumentParser):
    """(command words, option strings) of every runnable command."""
    for path, leaf in leaf_parsers(parser):
        yield path, {option for action in leaf._actions for option in action.option_strings}


def test_the_cli_reference_lists_every_command_and_option():
    reference = Path(__file__).parents[1].joinpath("docs", "cli.md").read_text()
    block = reference.split("```text", 1)[1].split("```", 1)[0]
    lines = {}
    for line in block.strip().splitlines():
        words = line.split()
        assert words[0] == PROG, line
        command = tuple(word for word in words[1:3] if word.isalpha() and not word.isupper())
        lines[command] = line
    commands = dict(leaf_commands(build_parser()))
    assert set(lines) == set(commands), set(lines) ^ set(commands)
    for command, options in commands.items():
        for option in options - SHARED_OPTIONS:
            assert f"{option} " in lines[command] + " " or f"{option}]" in lines[command], (command, option)
    # what a line promises of an option's values, the parser keeps: "--opt NAME ..." takes several
    # at once (where "--opt X [--opt X ...]" says it repeats), "--opt a|b|c" exactly those choices
    actions = {path: {name: action for action in leaf._actions for name in action.option_strings}
               for path, leaf in leaf_parsers(build_parser())}  # fmt: skip
    for command, line in lines.items():
        for option in re.findall(r"(--[\w-]+) [A-Z][A-Z.]* \.\.\.", line):
            repeated = line.count(f"{option} ") > 1
            assert repeated or actions[command][option].nargs in ("+", "*"), (command, option)
        for option, values in re.findall(r"(--[\w-]+) ([\w.-]+(?:\|[\w.-]+)+)", line):
            choices = actions[command][option].choices
            if choices is not None:
                assert set(values.split("|")) == set(map(str, choices)), (command, option, values)


def test_teacher_show_lists_the_bundled_teachers_beside_the_cached(tmp_path):
    empty = run("teacher", "show", "--home", str(tmp_path))
    assert empty.returncode == 0 and empty.stdout.startswith("no cached teachers in"), empty.stdout
    # the tiny preset's one-step teacher of the synthetic default ships in the package
    (row,) = [line.split() for line in empty.stdout.splitlines() if line.startswith("c227d6ac3217da6d")]
    assert row[1:3] == ["h36m", "tiny"] and row[4] == "bundled", row
    listed = json.loads(run("teacher", "show", "--json", "--home", str(tmp_path)).stdout)
    assert [(entry["key"], entry["where"]) for entry in listed] == [("c227d6ac3217da6d", "bundled")]


GPU_CHECK = Path(__file__).parents[1] / "scripts" / "gpu-check"


def test_gpu_check_commands_are_ones_the_parser_takes():
    """scripts/gpu-check cannot run here, but every swiftdiff-study call in it must parse."""
    import re
    import shlex

    text = GPU_CHECK.read_text().replace("\\\n", " ")
    calls = re.findall(r'"\$\{study\[@\]\}" ([^)\n]+)', text)
    assert len(calls) >= 8, calls
    for call in calls:
        arguments = shlex.split(call.replace("$SWIFTDIFF_HOME", "/h").replace("$key", "k").replace("$out", "/o"))
        build_parser().parse_args(arguments)  # refuses (and fails the test) an unknown command or option


def test_gpu_check_without_a_gpu_is_one_line_and_exit_2(tmp_path):
    if __import__("torch").cuda.is_available():
        pytest.skip("a CUDA device is here: gpu-check would run")
    command = ["bash", str(GPU_CHECK), str(tmp_path / "out")]
    result = subprocess.run(command, capture_output=True, text=True, timeout=120)
    assert_user_error(result, "gpu-check: no CUDA device here")
    assert not (tmp_path / "out").exists()
