"""Each benchmark in its smoke mode, as CI runs them: it finishes and appends its section. (Speed
is what they measure; nothing here asserts on it.)"""

import subprocess
import sys

import pytest

pytestmark = pytest.mark.slow  # the benchmarks run as subprocesses, training and spawning workers


@pytest.mark.parametrize(
    ("name", "extra"),
    [("latency", []), ("latency", ["--breakdown"]), ("service", []), ("search", ["--home", "{home}"]),
     ("realtime", []), ("stage2", []), ("validation", []), ("timing", [])],
)  # fmt: skip
def test_benchmark_smoke(name, extra, tmp_path):
    results = tmp_path / "RESULTS.md"
    extra = [argument.format(home=tmp_path / "home") for argument in extra]
    done = subprocess.run(
        [sys.executable, "-m", f"benchmarks.{name}", "--smoke", "--results", str(results), *extra],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    text = results.read_text()
    assert text.startswith("# Benchmark results") and "(smoke)" in text and "Machine: " in text
    assert text.count("\n| ") >= 3  # a table with rows
