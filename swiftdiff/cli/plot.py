"""`plot progress` (the paper's Fig. 3) and `plot predictions` (Fig. 4), as PNG and SVG, the
predictions optionally as a GIF too; `report` draws the same figures beside its tables."""

import argparse
import re
import tempfile
from pathlib import Path

import optuna
import torch

from swiftdiff.checkpoint import load_checkpoint
from swiftdiff.cli.common import add_device, add_home, add_quiet, device_from
from swiftdiff.errors import SwiftDiffError
from swiftdiff.figures import save_figure
from swiftdiff.figures.predictions import most_multimodal_window, prediction_grid, sample_futures, write_gif
from swiftdiff.figures.progress import progress_figure, study_progress
from swiftdiff.prediction import Predictor
from swiftdiff.study.coordinator import StudyError, open_study, spec_data, study_teacher
from swiftdiff.study.reading import chosen_trial, export_trial, has_completed
from swiftdiff.study.spec import spec_from_dict
from swiftdiff.study.storage import mask, storage_url, stored_study_names

FORMATS = ("png", "svg")


def register(subparsers: argparse._SubParsersAction) -> None:
    plot = subparsers.add_parser("plot", help="figures: search progress, predicted motion")
    kinds = plot.add_subparsers(title="figures", metavar="FIGURE", required=True)

    progress = kinds.add_parser("progress", help="objective per trial and best so far (pareto: the front), per study")
    progress.add_argument("--study", action="append", help="studies to draw (default: every swiftdiff study there)")
    _common(progress)
    progress.set_defaults(action=run_progress)

    predictions = kinds.add_parser(
        "predictions", help="stick figures of sampled futures: the teacher, the one-step model, the chosen SwiftDiff"
    )
    predictions.add_argument("--study", required=True, help="the study whose trial is drawn")
    predictions.add_argument("--trial", type=int, help="trial number (default: the best; pareto studies need one)")
    predictions.add_argument("--window", type=int, help="test window index (default: the most multimodal one)")
    predictions.add_argument("--samples", type=int, default=3, help="futures drawn per model (default: 3)")
    predictions.add_argument("--seed", type=int, default=0, help="noise seed, the same for every model")
    predictions.add_argument("--gif", action="store_true", help="also write an animated GIF")
    _common(predictions)
    for add in (add_device, add_quiet):
        add(predictions)
    predictions.set_defaults(action=run_predictions)


def _common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--storage", help="database URL (default: $SWIFTDIFF_STORAGE or sqlite:///storage/swiftdiff.db)"
    )
    parser.add_argument("--out-dir", type=Path, help="where the figures go (default: HOME/figures)")
    add_home(parser)


def safe_name(name: str) -> str:
    return re.sub(r"[^\w.-]", "_", name)


def swiftdiff_studies(url: str, names: list[str] | None) -> list[tuple[optuna.Study, dict]]:
    """The named studies, or every study of the storage that swiftdiff made."""
    found = []
    for name in names or stored_study_names(url):
        try:
            study, _, record = open_study(name, url)
        except StudyError:
            if names:
                raise
            continue  # a study some other tool made in the same database
        found.append((study, record))
    return found


def draw_progress(studies: list[tuple[optuna.Study, dict]], out_dir: Path) -> list[Path]:
    done = [(study, record) for study, record in studies if has_completed(study)]
    if not done:
        raise SwiftDiffError("no swiftdiff study with a completed trial to plot")
    return save_figure(progress_figure([study_progress(study, record["case"]) for study, record in done]),
                       out_dir / "progress")  # fmt: skip


def draw_predictions(
    study: optuna.Study, record: dict, trial: optuna.trial.FrozenTrial, home: Path, out_dir: Path, *,
    device: torch.device, window: int | None = None, samples: int = 3, seed: int = 0, gif: bool = False,
    progress: bool = True,
) -> list[Path]:  # fmt: skip
    """The teacher (S steps, where its checkpoint can be found), the one-step TransFusion and the
    trial's SwiftDiff on one test window."""
    if samples < 1:
        raise SwiftDiffError(f"--samples must be at least 1, got {samples}")
    teacher = study_teacher(record, home)
    data = spec_data(spec_from_dict(record["spec"]))
    teacher.check_data(data)
    windows = data.windows("test")
    index = most_multimodal_window(data.multimodal_gt("test").sizes()) if window is None else window
    if not 0 <= index < len(windows):
        raise SwiftDiffError(f"--window {index} is out of range: the test split has {len(windows)} windows")
    predictors = {}
    multi_step = teacher.multi_step_checkpoint()
    if multi_step is not None:
        name = f"TransFusion ({multi_step.num_sampling_steps} steps)"
        predictors[name] = Predictor.from_checkpoint(multi_step, device)
    predictors["one-step TransFusion"] = teacher.predictor(device)
    with tempfile.TemporaryDirectory() as folder:
        path = export_trial(study, trial, home, Path(folder) / "chosen.pt")
        student = load_checkpoint(path)
    shape = f"{student.model_config['num_layers']}x{student.model_config['latent_dim']}"
    predictors[f"SwiftDiff {shape} (trial {trial.number})"] = Predictor.from_checkpoint(student, device)
    models = sample_futures(predictors, windows[index], data.config, samples=samples, seed=seed)
    stem = out_dir / f"predictions-{safe_name(study.study_name)}"
    title = f"{study.study_name} ({record['case']}): {data.config.name} test window {index}"
    paths = save_figure(prediction_grid(windows[index], data.config, models, title=title), stem)
    if gif:
        paths.append(write_gif(windows[index], data.config, models, stem.with_suffix(".gif"), progress=progress))
    return paths


def run_progress(args: argparse.Namespace) -> int:
    url = storage_url(args.storage)
    studies = swiftdiff_studies(url, args.study)
    if not studies:
        raise SwiftDiffError(f"no swiftdiff study in {mask(url)}")
    for path in draw_progress(studies, args.out_dir or args.home / "figures"):
        print(f"wrote {path}")
    return 0


def run_predictions(args: argparse.Namespace) -> int:
    study, _, record = open_study(args.study, storage_url(args.storage))
    trial = chosen_trial(study, args.trial)
    paths = draw_predictions(
        study, record, trial, args.home, args.out_dir or args.home / "figures", device=device_from(args),
        window=args.window, samples=args.samples, seed=args.seed, gif=args.gif, progress=not args.quiet,
    )  # fmt: skip
    for path in paths:
        print(f"wrote {path}")
    return 0

