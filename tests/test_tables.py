"""The paper's table as printed and written: a model worse than holding still is marked."""

import csv

from swiftdiff.metrics import METRIC_NAMES
from swiftdiff.tables import format_text, legend, write_tables


def _row(name: str, ade: float, still: float | None) -> dict:
    metrics = dict.fromkeys(METRIC_NAMES, 0.5) | {"ADE-B": ade}
    row = {"name": name, "steps": 1, "params": 540_000, "inference_time": 0.0044, "metrics": metrics}
    return row if still is None else row | {"last_pose_ade": still}


def test_a_model_worse_than_holding_still_is_marked(tmp_path):
    results = [_row("teacher", 0.229, 0.346), _row("exploded student", 45.0, 0.346), _row("last pose", 0.346, None)]
    text = format_text(results).splitlines()
    assert text[0].rstrip().endswith("ADE-B / last pose")
    assert text[2].rstrip().endswith("0.66x")  # 0.229 / 0.346
    assert text[3].rstrip().endswith("130.06x WORSE than holding still")
    assert text[4].rstrip().endswith("-")
    csv_path, md_path = write_tables(results, tmp_path, notes=["a note first"])
    rows = list(csv.reader(csv_path.open()))
    assert rows[0][-1] == "ade_b_over_last_pose" and rows[1][-1] == "0.661850" and rows[3][-1] == ""
    markdown = md_path.read_text()
    assert markdown.startswith("> a note first\n\n| Model") and "WORSE than holding still |" in markdown
    # beneath the table, what its columns mean, with the K the rows were evaluated at where known
    assert "\n\nK futures of each test window. APD: the mean distance between them" in markdown
    assert legend([results[0] | {"samples": 50}])[0].startswith("K = 50 futures of each test window.")
