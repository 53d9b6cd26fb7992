"""The paper's results table, printed and written as CSV and Markdown."""

import csv
import textwrap
from collections.abc import Sequence
from pathlib import Path

from swiftdiff.data import MotionData
from swiftdiff.files import written_whole
from swiftdiff.metrics import METRIC_NAMES
from swiftdiff.models import parameter_count
from swiftdiff.prediction import Predictor, evaluate, last_pose_metrics
from swiftdiff.timing import time_predictions

GROUPS = ("ADE", "FDE", "MMADE", "MMFDE")


def against_still(result: dict) -> str:
    """A model's ADE-B as a ratio to holding the last pose on the same windows, marked where it is
    not below it: a model worse than standing still is never just a row of numbers."""
    still = result.get("last_pose_ade")
    if still is None:
        return "-"
    ratio = result["metrics"]["ADE-B"] / still
    return f"{ratio:.2f}x" + (" WORSE than holding still" if ratio >= 1.0 else "")


def table_rows(results: list[dict]) -> tuple[list[str], list[list[str]]]:
    """One row a model: name, steps, parameters, inference time, APD, each metric's B / M / W, then
    ADE-B against holding the last pose."""
    header = ["Model", "Steps", "Parameters", "Inference time (s)", "APD (m)", *(f"{g}-B/M/W (m)" for g in GROUPS),
              "ADE-B / last pose"]  # fmt: skip
    rows = []
    for result in results:
        metrics = result["metrics"]
        triples = [" / ".join(f"{metrics[f'{g}-{s}']:.3f}" for s in "BMW") for g in GROUPS]
        time = result.get("inference_time")
        rows.append([
            result["name"], str(result["steps"]), f"{result['params'] / 1e6:.2f}M",
            f"{time:.4g}" if time is not None else "-", f"{metrics['APD']:.3f}", *triples, against_still(result),
        ])  # fmt: skip
    return header, rows


def align(header: list[str], rows: list[list[str]]) -> str:
    """Columns padded to their widest cell, a rule under the header."""
    widths = [max(len(cell) for cell in column) for column in zip(header, *rows, strict=True)]
    lines = ["  ".join(cell.ljust(width) for cell, width in zip(row, widths, strict=True)) for row in [header, *rows]]
    lines.insert(1, "  ".join("-" * width for width in widths))
    return "\n".join(lines)


def format_text(results: list[dict]) -> str:
    return align(*table_rows(results))


def legend(results: list[dict]) -> list[str]:
    """What the table's columns mean, for beneath it."""
    k = next((row["samples"] for row in results if "samples" in row), None)
    return textwrap.wrap(
        f"{f'K = {k}' if k else 'K'} futures of each test window. APD: the mean distance between them; ADE / FDE: the "
        "mean / last-frame distance to the true future; MMADE / MMFDE: the same to the futures of similar windows "
        "(the multimodal ground truth); -B / -M / -W: the best / median / worst of the K; distances in metres over "
        "all joints. Inference time: the plain mean of unpaired runs predicting the K futures of one observation "
        "(a study's trials time the student paired with the teacher instead, and take the median: Time_s).",
        width=110,
    )  # fmt: skip


def format_markdown(results: list[dict]) -> str:
    header, rows = table_rows(results)
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def model_row(
    name: str, predictor: Predictor, data: MotionData, *, samples: int, seed: int = 0, progress: bool = True
) -> dict:
    """One model's row: its sampling steps, size, mean time for `samples` futures of one observation,
    the metrics on the test windows and the ADE of holding the last pose on them."""
    return {
        "name": name, "steps": predictor.sampler.num_steps, "params": parameter_count(predictor.model),
        "inference_time": time_predictions(predictor, samples=samples).mean, "samples": samples,
        "metrics": evaluate(predictor, data, samples=samples, seed=seed, progress=progress),
        "last_pose_ade": last_pose_metrics(data)["ADE-B"],
    }  # fmt: skip


def write_tables(
    results: list[dict],
    out_dir: Path,
    stem: str = "evaluation",
    figures: Sequence[Path] = (),
    notes: Sequence[str] = (),
) -> tuple[Path, Path]:
    """CSV and Markdown; the Markdown opens with `notes` and embeds `figures` (files in `out_dir`)
    under the table."""
    out_dir.mkdir(parents=True, exist_ok=True)
    csv_path, md_path = out_dir / f"{stem}.csv", out_dir / f"{stem}.md"
    with written_whole(csv_path) as partial, partial.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["model", "steps", "params", "inference_time_s", *METRIC_NAMES, "ade_b_over_last_pose"])
        for result in results:
            time, still = result.get("inference_time"), result.get("last_pose_ade")
            writer.writerow([
                result["name"], result["steps"], result["params"], "" if time is None else f"{time:.6g}",
                *(f"{result['metrics'][name]:.6f}" for name in METRIC_NAMES),
                "" if still is None else f"{result['metrics']['ADE-B'] / still:.6f}",
            ])  # fmt: skip
    embedded = "".join(f"\n![{path.stem}]({path.relative_to(out_dir)})\n" for path in figures)
    with written_whole(md_path) as partial:
        legend_text = " ".join(legend(results))
        partial.write_text("".join(f"> {note}\n\n" for note in notes) + format_markdown(results) + f"\n{legend_text}\n"
                           + embedded)  # fmt: skip
    return csv_path, md_path
