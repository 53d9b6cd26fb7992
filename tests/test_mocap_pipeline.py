"""Bringing one's own motion capture: `data import` on the two real CMU clips, the data checks
before training, and the whole pipeline on the imported data."""

import json
import sqlite3
from pathlib import Path

import numpy as np
import pytest

from swiftdiff.data.h36m import H36M_FILE, H36M_KEY, read_h36m_file
from swiftdiff.data.synthetic import write_synthetic
from tests.test_cli import assert_one_line_error, run


@pytest.fixture
def cmu_source(tmp_path, cmu_clips):
    """The clips as a lab would lay them out: one folder per subject, and a clip too short for a window."""
    for clip, subject in (("01_01", "01"), ("12_01", "12")):
        (tmp_path / "src" / subject).mkdir(parents=True)
        (tmp_path / "src" / subject / f"{clip}.bvh").write_bytes((cmu_clips / f"{clip}.bvh").read_bytes())
    head, motion = (cmu_clips / "12_01.bvh").read_text().split("MOTION\n")
    rows = motion.splitlines()[2:]
    short = f"{head}MOTION\nFrames: 240\nFrame Time: .0083333\n" + "\n".join(rows[:240]) + "\n"
    (tmp_path / "src" / "01" / "01_short.bvh").write_text(short)  # 2 s: 100 frames at 50 Hz
    return tmp_path / "src"


def test_import_then_info_counts_the_short_clip(tmp_path, cmu_source, capsys):
    from swiftdiff.cli import main

    out = tmp_path / "cmu"
    imported = ["data", "import", str(cmu_source), "--out", str(out), "--layout", "h36m", "--quiet"]
    assert main([*imported, "--val-fraction", "0.2"]) == 0
    printed = capsys.readouterr()
    assert "rig cmu" in printed.out and "test subjects 12" in printed.out
    assert "validation subjects none (the last 20% of each training sequence)" in printed.out
    assert "notice: skipped 1 train sequence(s) shorter than a window (125 frames)" in printed.err
    manifest = json.loads((out / "swiftdiff-import.json").read_text())
    assert [f["frames_out"] for f in manifest["files"]] == [1147, 100, 218]
    assert manifest["split"]["val_fraction"] == 0.2
    assert main(["data", "info", str(out), "--json"]) == 0  # the import's fraction, not given again
    summary = json.loads(capsys.readouterr().out)
    assert summary["windows"] == {"train": 32, "val": 5, "test": 4} and summary["skipped_short"]["train"] == 1
    # the body in metres: the legs scaled to an adult's by --units auto, the CMU head End Site 10 cm up
    body = summary["body_m"]
    assert 0.85 < body["leg"] < 0.95 and 1.3 < body["height"] < 1.9 and body["head_top_above_head"] > 0.05
    assert summary["validation"] == "the last 0.2 of each training sequence"


def test_bad_imports_are_one_line(tmp_path, cmu_source, capsys):
    base = ["data", "import", str(cmu_source), "--layout", "h36m", "--quiet", "--out"]
    assert_one_line_error(capsys, [*base, str(tmp_path / "a"), "--units", "parsec"], "--units 'parsec'")
    assert_one_line_error(capsys, [*base, str(tmp_path / "b"), "--test-subjects", "99"], "no subject 99")
    (tmp_path / "rig.yaml").write_text("joints: {pelvis: Hips, knee: LeftLeg}")
    assert_one_line_error(
        capsys, [*base, str(tmp_path / "c"), "--rig", str(tmp_path / "rig.yaml")], "unknown roles knee"
    )
    (tmp_path / "lab.yaml").write_text("joints: {pelvis: Hips, neck: Neck}")
    assert_one_line_error(
        capsys, [*base, str(tmp_path / "d"), "--rig", str(tmp_path / "lab.yaml")], "rig 'lab' cannot place", "head"
    )
    assert not any((tmp_path / name).exists() for name in "abcd")
    # a folder of clips given where a dataset is wanted: what converts it
    assert_one_line_error(capsys, ["data", "info", str(cmu_source)], "holds BVH clips", "data import")


def test_an_import_whose_validation_comes_out_empty_is_refused_with_what_fixes_it(tmp_path, cmu_source, capsys):
    from swiftdiff.cli import main
    from swiftdiff.data import load_dataset

    (cmu_source / "01" / "01_short.bvh").unlink()
    # one training recording whose last 10 % (115 frames) is shorter than a window: no validation
    # at the default fraction, which 0.15 (172 of its 1147 frames) fixes
    out = tmp_path / "cmu"
    imported = ["data", "import", str(cmu_source), "--out", str(out), "--layout", "h36m", "--quiet"]
    assert_one_line_error(capsys, imported, "at validation fraction 0.1 this data has no validation windows",
                          "--val-fraction 0.15 (the smallest that gives", "nothing was written")  # fmt: skip
    assert sorted(path.name for path in tmp_path.iterdir()) == ["src"]  # no folder, no partial one
    assert_one_line_error(capsys, [*imported, "--val-fraction", "0.105"], "at validation fraction 0.105", "0.15")
    assert main([*imported, "--val-fraction", "0.15"]) == 0
    data = load_dataset("h36m", out)  # every later load holds out the import's 15 %
    assert len(data.windows("val")) > 0 and data.fingerprint == load_dataset("h36m", out, 0.15).fingerprint
    assert load_dataset("h36m", out, 0.3).fingerprint != data.fingerprint  # and a fraction given still rules


def one_short_training_recording(folder: Path) -> Path:
    """H36M files holding one training recording of 20 s at 50 Hz (its last 10 %, 100 frames, is
    shorter than a window, and there is no other recording to hold out) and the two test subjects."""
    write_synthetic(folder, "h36m", seed=1, seconds=20, per_subject=1)
    recordings = read_h36m_file(folder / H36M_FILE)
    np.savez(folder / H36M_FILE, **{H36M_KEY: {subject: recordings[subject] for subject in ("S1", "S9", "S11")}})
    return folder


def test_empty_validation_is_refused_before_any_training(tmp_path, capsys):
    data = one_short_training_recording(tmp_path / "short")
    capsys.readouterr()
    home = tmp_path / "home"
    build = ["teacher", "build", "--preset", "tiny", "--data", str(data), "--home", str(home), "--quiet"]
    assert_one_line_error(capsys, build, "no validation windows", "--val-subjects NAME", "--val-fraction")
    assert not (home / "teachers").exists()
    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps({
        "name": "short", "dataset": "h36m", "preset": "tiny", "data": str(data), "case": "balance",
        "search_space": {"lr": {"low": 1e-3, "high": 1e-1, "log": True}, "num_layers": {"low": 1, "high": 2},
                         "latent_dim": {"low": 16, "high": 32}},
        "budget": {"trials": 2, "parallel": 1},
    }))  # fmt: skip
    storage = f"sqlite:///{tmp_path / 'db.sqlite'}"
    create = ["create", "--spec", str(spec), "--storage", storage, "--home", str(home), "--quiet"]
    # a spec's split is the spec's to change: create names its fields, not options it does not take
    assert_one_line_error(capsys, create, "no validation windows", "validation.subjects", "validation.fraction")
    assert not (home / "teachers").exists() and not (tmp_path / "db.sqlite").exists()
    # the shipped spec for imported data, the folder given on the command line
    shipped = ["create", "--spec", "studies/mocap.yaml", "--data", str(data), "--storage", storage, *create[5:]]
    assert_one_line_error(capsys, shipped, f"the data ({data.resolve()}", "no validation windows")
    assert not (home / "teachers").exists() and not (tmp_path / "db.sqlite").exists()


@pytest.mark.slow  # trains a micro teacher and runs a study through subprocesses
def test_the_whole_pipeline_on_the_cmu_clips(tmp_path, cmu_source):
    data, home = tmp_path / "cmu", tmp_path / "home"
    storage = f"sqlite:///{tmp_path / 'db.sqlite'}"
    on_home = ["--home", str(home), "--quiet"]
    spec = tmp_path / "cmu.json"
    spec.write_text(json.dumps({
        "name": "cmu", "dataset": "h36m", "preset": "micro", "data": str(data), "case": "balance",
        "search_space": {"lr": {"low": 1e-4, "high": 1e-2, "log": True}, "num_layers": {"low": 1, "high": 2},
                         "latent_dim": {"low": 16, "high": 32, "step": 16}},
        "timing": {"samples": 4, "runs": 2},
        "budget": {"trials": 3, "parallel": 1}, "sampler": {"n_startup_trials": 2, "seed": 0},
    }))  # fmt: skip
    steps = [
        ("data", "import", str(cmu_source), "--out", str(data), "--layout", "h36m", "--test-subjects", "12",
         "--val-fraction", "0.2", "--quiet"),
        ("data", "info", str(data)),  # the import's 20 % from here on: no command or spec gives it again
        ("teacher", "build", "--preset", "micro", "--data", str(data), *on_home),
        ("create", "--spec", str(spec), "--storage", storage, *on_home),
        ("launch", "--study", "cmu", "-n", "1", "--storage", storage, *on_home),
        ("report", "--study", "cmu", "--samples", "4", "--out-dir", str(tmp_path / "report"), "--storage", storage,
         *on_home),
    ]  # fmt: skip
    outputs = []
    for step in steps:
        result = run(*step)
        assert result.returncode == 0, (step, result.stderr)
        outputs.append(result.stdout)
    assert "val              1 sequences      229 frames      5 windows" in outputs[1]
    assert outputs[2].startswith("built: teacher")
    with sqlite3.connect(tmp_path / "db.sqlite") as db:
        states = [row[0] for row in db.execute("SELECT state FROM trials")]
    assert states == ["COMPLETE"] * 3
    report = (tmp_path / "report" / "report.md").read_text()
    assert report.startswith("> preset 'micro' is a smoke test that learns nothing")
    assert "note: preset 'micro' is a smoke test" in outputs[5]
    assert "body         median leg" in outputs[1]
    assert "One-step TransFusion" in report and "SwiftDiff, balance (cmu)" in report
