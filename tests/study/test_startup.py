"""The commands that train nothing start without torch (docs/development.md, "Start-up"): each is
run in a fresh interpreter that then says which heavy modules it imported."""

import json
import subprocess
import sys

from tests.study.conftest import cli

HEAVY = ("torch", "scipy.signal", "matplotlib")
PROBE = """
import json, sys
from swiftdiff.cli import main
try:
    code = main(sys.argv[1:])
except SystemExit as exit:  # argparse's --help
    code = exit.code
print(json.dumps({"code": code, "imported": [name for name in HEAVY if name in sys.modules]}))
""".replace("HEAVY", repr(HEAVY))


def imported_by(*args: str) -> tuple[str, dict]:
    result = subprocess.run([sys.executable, "-c", PROBE, *args], capture_output=True, text=True, timeout=120)
    *output, probe = result.stdout.strip().splitlines()
    return "\n".join(output), json.loads(probe)


def test_help_imports_no_heavy_module():
    for args in (["--help"], ["create", "--help"], ["data", "import", "--help"], ["predict", "--help"]):
        output, probe = imported_by(*args)
        assert probe == {"code": 0, "imported": []}, (args, probe)
        assert output.startswith("usage: swiftdiff-study")


def test_status_and_best_read_a_study_without_torch(micro_spec, home, tmp_path, capsys):
    url = f"sqlite:///{tmp_path / 'study.db'}"
    spec = micro_spec(budget={"trials": 1, "parallel": 1})
    common = ["--storage", url, "--home", str(home)]
    assert cli(capsys, "create", "--spec", str(spec), "--no-build", "--quiet", *common)[0] == 0
    assert cli(capsys, "worker", "--study", "svc", *common)[0] == 0

    output, probe = imported_by("status", "--study", "svc", "--storage", url)
    assert probe == {"code": 0, "imported": []} and output.startswith("study svc: 1 of 1 finished (complete 1")
    output, probe = imported_by("best", "--study", "svc", "--storage", url)
    assert probe == {"code": 0, "imported": []} and output.startswith("best trial 0 of 'svc'")
    rows = {line.split()[0]: line for line in output.splitlines()[1:] if line.startswith("  ")}
    assert rows["ratio_err"].endswith("eq. 11: the mean of that distance over the size of the teacher's output")
    assert " s, Time_s: " in rows["inference_time"] and " m, validation ADE-B: " in rows["ade_b"]  # with units
