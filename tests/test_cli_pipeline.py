"""teacher build / show / import, distill and evaluate end to end, as a user runs them."""

import csv
import re

import pytest
import torch

from swiftdiff.checkpoint import load_checkpoint
from swiftdiff.cli import main
from swiftdiff.models import TransFusionDenoiser
from swiftdiff.models.packed import packing_available
from tests.test_cli import assert_user_error, run, run_process

pytestmark = pytest.mark.slow  # trains teachers and students through subprocesses


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli")
    data = root / "data"
    assert run("data", "synth", "--out", str(data), "--seconds", "26", "--sequences", "1").returncode == 0
    return root, data


@pytest.fixture(scope="module")
def built(workspace):
    root, data = workspace
    common = ["--data", str(data), "--home", str(root / "home"), "--quiet", "--device", "cpu"]
    quick = ["--teacher-epochs", "1", "--stage1-epochs", "1"]
    first = run("teacher", "build", "--preset", "micro", *common, *quick)
    assert first.returncode == 0, first.stderr
    key = re.search(r"teacher ([0-9a-f]{16})", first.stdout).group(1)
    return root, data, common, quick, first, key


def test_build_then_hit(built):
    root, _data, common, quick, first, key = built
    assert first.stdout.startswith("built:")
    assert "note: preset 'micro' is a smoke test that learns nothing" in first.stdout
    second = run("teacher", "build", "--preset", "micro", *common, *quick)
    assert second.returncode == 0 and second.stdout.startswith("cache hit:") and key in second.stdout
    listing = run("teacher", "show", "--home", str(root / "home"))
    assert listing.returncode == 0 and key in listing.stdout
    detail = run("teacher", "show", key[:8], "--home", str(root / "home"))
    assert detail.returncode == 0 and "acc_teacher" in detail.stdout


def test_distill_then_evaluate(built):
    root, _data, common, _, _, key = built
    student = root / "student.pt"
    result = run(
        "distill", "--teacher", key, "--layers", "2", "--dim", "32", "--epochs", "1", "--out", str(student), *common
    )
    assert result.returncode == 0, result.stderr
    assert '"ratio_err"' in result.stdout and student.is_file()
    one_step = root / "home" / "teachers" / key / "one_step.pt"
    table = run(
        "evaluate", "--checkpoint", str(one_step), "--checkpoint", str(student), "--samples", "5", "--baseline",
        "--out-dir", str(root / "report"), "--home", str(root / "home"), "--quiet", "--device", "cpu",
    )  # fmt: skip
    assert table.returncode == 0, table.stderr
    assert (
        "One-step TransFusion" in table.stdout and "SwiftDiff" in table.stdout and "Last observed pose" in table.stdout
    )
    markdown = (root / "report" / "evaluation.md").read_text()
    assert markdown.count("\n") == 8 and "ADE-B/M/W" in markdown and "Constant velocity" in markdown
    assert "-B / -M / -W: the best / median / worst of the K" in markdown  # the columns spelled out beneath
    assert "futures of each test window" in table.stdout
    assert (root / "report" / "evaluation.csv").read_text().startswith("model,steps,params,inference_time_s,APD,ADE-B")


@pytest.mark.skipif(not packing_available("bfloat16"), reason="no bfloat16 products on this CPU")
def test_evaluate_in_bfloat16_stays_close_to_float32(built):
    root, _data, common, _, _, key = built
    student = root / "student-bf16.pt"
    distilled = run("distill", "--teacher", key, "--layers", "2", "--dim", "64", "--epochs", "2",
                    "--precision", "bfloat16", "--out", str(student), *common)  # fmt: skip
    assert distilled.returncode == 0, distilled.stderr
    assert load_checkpoint(student).meta["precision"] == "bfloat16"
    metrics = {}
    for precision in ("float32", "bfloat16"):
        out = root / f"report-{precision}"
        table = run("evaluate", "--checkpoint", str(student), "--samples", "5", "--precision", precision,
                    "--out-dir", str(out), "--home", str(root / "home"), "--quiet", "--device", "cpu")  # fmt: skip
        assert table.returncode == 0, table.stderr
        (metrics[precision],) = csv.DictReader((out / "evaluation.csv").open())
    for name in ("APD", "ADE-B", "FDE-B", "MMADE-B"):
        assert float(metrics["bfloat16"][name]) == pytest.approx(float(metrics["float32"][name]), rel=1e-2)
    refused = run("evaluate", "--checkpoint", str(student), "--precision", "half")  # argparse: usage, then the error
    assert refused.returncode == 2 and "--precision: invalid choice: 'half'" in refused.stderr
    assert "Traceback" not in refused.stderr


def test_import_of_a_released_state_dict(tmp_path):
    released = tmp_path / "h36m_transfusion.pt"
    torch.save(TransFusionDenoiser(input_feats=48).state_dict(), released)  # the paper's H36M size
    out = tmp_path / "teacher.pt"
    result = run("teacher", "import", "--checkpoint", str(released), "--dataset", "h36m", "--out", str(out))
    assert result.returncode == 0, result.stderr
    assert "20 DDIM steps" in result.stdout and out.is_file()
    assert_user_error(
        run("teacher", "import", "--checkpoint", str(released), "--dataset", "amass", "--out", str(tmp_path / "x.pt")),
        "does not fit the TransFusionDenoiser",
    )
    assert not (tmp_path / "x.pt").exists()
    code = main(["teacher", "import", "--checkpoint", str(released), "--dataset", "h36m", "--steps", "3",
                 "--out", str(tmp_path / "y.pt")])  # fmt: skip
    assert code == 2 and not (tmp_path / "y.pt").exists()


def test_evaluate_with_steps_the_schedule_cannot_run(built, capsys):
    root, data, *_ = built
    teacher = next((root / "home" / "teachers" / "trained").glob("*/teacher.pt"))
    code = main(["evaluate", "--checkpoint", str(teacher), "--data", str(data), "--steps", "1000", "--quiet"])
    error = capsys.readouterr().err.strip()
    assert code == 2 and len(error.splitlines()) == 1 and "would start at t = 1000" in error


def test_bad_input(built, tmp_path):
    _root, data, common, _, _, _ = built
    broken = tmp_path / "broken.pt"
    broken.write_bytes(b"\x80\x04garbage")
    # the entry point's own exit code and stderr, in an interpreter of its own; the rest in this one
    assert_user_error(run_process("evaluate", "--checkpoint", str(broken), "--data", str(data)), "broken.pt")
    assert_user_error(
        run("distill", "--teacher", "ffff", "--out", str(tmp_path / "s.pt"), *common), "no cached teacher"
    )
    assert_user_error(run("teacher", "build", "--preset", "h36m", "--home", str(tmp_path)), "needs --data")
    assert_user_error(run("teacher", "build", "--teacher", str(broken), *common), "broken.pt")
    assert_user_error(run("evaluate", "--checkpoint", str(broken), "--device", "cuda:3"), "cuda:3")


@pytest.mark.parametrize(
    ("option", "value"), [("--lr", "-1"), ("--layers", "0"), ("--dim", "-8"), ("--epochs", "0"), ("--grad-clip", "0")]
)
def test_distill_refuses_overrides_the_spec_would_refuse(built, tmp_path, capsys, option, value):
    _root, _data, common, _, _, key = built
    out = tmp_path / "s.pt"
    code = main(["distill", "--teacher", key, "--preset", "micro", option, value, "--out", str(out), *common])
    error = capsys.readouterr().err.strip()
    if option in ("--lr", "--grad-clip"):  # a float is checked where the spec's own values are
        expected = f"swiftdiff-study: error: {option}: must be positive, got {float(value)}"
    else:  # a count is refused by the parser, before any work
        expected = (
            f"swiftdiff-study: error: argument {option}: must be a whole number of at least 1, got {value}"
            " (see swiftdiff-study distill --help)"
        )
    assert code == 2 and error == expected
    assert not out.exists()


def test_a_student_that_diverges_is_one_line_and_no_file(built, tmp_path, capsys):
    _root, _data, common, _, _, key = built
    out = tmp_path / "s.pt"
    code = main(["distill", "--teacher", key, "--preset", "micro", "--lr", "5", "--epochs", "4", "--out", str(out),
                 *common])  # fmt: skip
    lines = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and "training diverged" in lines[0], lines
    assert "try a lower learning rate than 5" in lines[0] and not out.exists()
