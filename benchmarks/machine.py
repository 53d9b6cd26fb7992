"""What every benchmark records beside its numbers: the machine, and the row it appends to
benchmarks/RESULTS.md."""

import datetime
import os
import platform
from pathlib import Path

import torch

from swiftdiff.device import cpu_features, cpu_model

RESULTS = Path(__file__).parent / "RESULTS.md"


def describe(device: torch.device | None = None) -> str:
    parts = [f"{cpu_model()} ({cpu_features()}), {os.cpu_count()} cores, {torch.get_num_threads()} threads"]
    if torch.cuda.is_available():
        parts.append(torch.cuda.get_device_name(device if device and device.type == "cuda" else 0))
    parts.append(f"torch {torch.__version__}, Python {platform.python_version()}")
    return "; ".join(parts)


def append_results(title: str, table: str, notes: str = "", path: Path = RESULTS) -> None:
    """Appends a dated section; the file only grows, so earlier rows stay for comparison."""
    stamp = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    section = f"\n## {title}, {stamp}\n\nMachine: {describe()}\n\n{table}\n"
    if notes:
        section += f"\n{notes}\n"
    if not path.exists():
        path.write_text("# Benchmark results\n\nAppended by the scripts in this folder; newest last.\n")
    with path.open("a") as handle:
        handle.write(section)


def markdown_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)
