"""`swiftdiff-study teacher ...`: train, import, build (stages 0-1, cached) and show teachers."""

import argparse
import json
import sys
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING

from swiftdiff.cli.common import (
    NON_NEGATIVE,
    POSITIVE,
    add_data,
    add_device,
    add_home,
    add_quiet,
    add_val_fraction,
    check_output_file,
    device_from,
    named_subjects,
    print_notices,
)
from swiftdiff.data import dataset_config, preset_data
from swiftdiff.presets import PRESETS, get_preset

if TYPE_CHECKING:
    import torch


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("teacher", help="the TransFusion teacher and the cached one-step teacher")
    commands = parser.add_subparsers(title="teacher commands", metavar="COMMAND", required=True)

    build = commands.add_parser(
        "build", help="stages 0-1 as needed, cached: a second call with the same inputs trains nothing"
    )
    build.add_argument("--preset", choices=sorted(PRESETS), default="tiny", help="sizes and schedules (default: tiny)")
    build.add_argument("--teacher", type=Path, help="an S-step teacher checkpoint to start from (skips stage 0)")
    build.add_argument("--teacher-epochs", type=POSITIVE, help="override the preset's stage-0 epochs")
    build.add_argument("--stage1-epochs", type=POSITIVE, help="override the preset's stage-1 epochs")
    build.add_argument("--seed", type=NON_NEGATIVE, default=0,
                       help="seed of stages 0 and 1 (default: 0); part of the key")
    for add in (add_data, add_val_fraction, add_home, add_device, add_quiet):
        add(build)
    build.set_defaults(action=run_build)

    train = commands.add_parser("train", help="stage 0 only: train a TransFusion teacher from scratch")
    train.add_argument("--preset", choices=sorted(PRESETS), default="tiny", help="sizes and schedule (default: tiny)")
    train.add_argument("--out", type=Path, required=True, help="checkpoint file to write")
    train.add_argument("--epochs", type=POSITIVE, help="override the preset's epochs")
    train.add_argument("--seed", type=NON_NEGATIVE, default=0, help="seed of the weights and the windows (default: 0)")
    for add in (add_data, add_val_fraction, add_home, add_device, add_quiet):
        add(train)
    train.set_defaults(action=run_train)

    imp = commands.add_parser("import", help="wrap a released TransFusion state dict as a teacher checkpoint")
    imp.add_argument("--checkpoint", type=Path, required=True, help="the plain state dict file")
    imp.add_argument("--dataset", choices=("h36m", "amass"), required=True, help="which paper configuration it has")
    imp.add_argument("--steps", type=POSITIVE, help="DDIM steps the teacher samples with (default: 20 H36M, 50 AMASS)")
    imp.add_argument("--out", type=Path, required=True, help="teacher checkpoint file to write")
    imp.set_defaults(action=run_import)

    show = commands.add_parser("show", help="list the cached one-step teachers, or show one")
    show.add_argument("key", nargs="?", help="a cached teacher's key (or its first characters)")
    show.add_argument("--json", action="store_true", help="print the manifest as JSON")
    add_home(show)
    show.set_defaults(action=run_show)


def run_build(args: argparse.Namespace) -> int:
    from swiftdiff.teachers.build import build_teacher
    from swiftdiff.teachers.entry import check_validation

    preset = get_preset(args.preset)
    data = preset_data(preset, args.data, args.val_fraction, named_subjects(args.val_subjects), home=args.home)
    print_notices(data)
    teacher, hit = build_teacher(
        preset, data, args.home, device=device_from(args), teacher_checkpoint=args.teacher, seed=args.seed,
        teacher_settings=preset.teacher_training.with_overrides(epochs=args.teacher_epochs),
        stage1_settings=preset.stage1.with_overrides(epochs=args.stage1_epochs), progress=not args.quiet,
    )  # fmt: skip
    print(f"{'cache hit' if hit else 'built'}: teacher {teacher.key} at {teacher.folder}")
    validation = teacher.validation
    print(f"Acc_t = {teacher.acc_teacher:.4f} m: best-of-{validation.acc_samples} ADE of the one-step teacher "
          f"on {len(validation.windows)} validation windows")  # fmt: skip
    check = check_validation(teacher, data)
    print(f"validation: {data.validation}; {check.describe()}")
    if not check.can_rank and not preset.smoke_test:
        print(f"warning: {check.advice(data)}", file=sys.stderr)
    if preset.warning():
        print(f"note: {preset.warning()}")
    return 0


def run_train(args: argparse.Namespace) -> int:
    from swiftdiff.checkpoint import save_checkpoint
    from swiftdiff.training.stages import train_teacher

    check_output_file(args.out)
    preset = get_preset(args.preset)
    data = preset_data(preset, args.data, args.val_fraction, named_subjects(args.val_subjects), home=args.home)
    print_notices(data)
    data.check_trainable()
    settings = preset.teacher_training.with_overrides(epochs=args.epochs)
    checkpoint = train_teacher(
        data, preset, device=device_from(args), seed=args.seed, settings=settings, progress=not args.quiet
    )
    save_checkpoint(args.out, checkpoint)
    print(f"wrote {args.out} (final loss {checkpoint.meta['final_loss']:.4g} after {checkpoint.meta['epochs']} epochs)")
    return 0


def _state_dict_of(path: Path) -> dict[str, "torch.Tensor"]:
    import torch

    from swiftdiff.checkpoint import CheckpointError, read_torch_file

    loaded = read_torch_file(path)
    for candidate in (
        loaded,
        *(loaded.get(key) for key in ("state_dict", "model", "model_dict") if isinstance(loaded, dict)),
    ):
        if isinstance(candidate, dict) and candidate and all(isinstance(v, torch.Tensor) for v in candidate.values()):
            return candidate
    raise CheckpointError(f"{path}: no state dict of tensors found in the file")


def run_import(args: argparse.Namespace) -> int:
    from swiftdiff.checkpoint import Checkpoint, load_weights, save_checkpoint
    from swiftdiff.dct import N_PRE
    from swiftdiff.diffusion import ddim_timesteps, one_step_timestep
    from swiftdiff.models import TransFusionConfig, build_denoiser

    check_output_file(args.out)
    preset = get_preset(args.dataset)
    config = dataset_config(args.dataset)
    steps = args.steps or preset.teacher_steps
    ddim_timesteps(steps)  # a number of steps the schedule cannot run, or that has no one-step t*,
    one_step_timestep(steps)  # is refused before any file is read
    model_config = TransFusionConfig(input_feats=config.input_feats, num_frames=N_PRE, **asdict(preset.teacher))
    state_dict = _state_dict_of(args.checkpoint)
    load_weights(build_denoiser(model_config), state_dict, f"{args.checkpoint}")
    checkpoint = Checkpoint(
        role="teacher", model_config=model_config, dataset=args.dataset,
        teacher_steps=steps, state_dict=state_dict,
        meta={"imported_from": str(args.checkpoint)},
    )  # fmt: skip
    save_checkpoint(args.out, checkpoint)
    print(f"wrote {args.out}: TransFusion {args.dataset} teacher, {checkpoint.teacher_steps} DDIM steps")
    return 0


def run_show(args: argparse.Namespace) -> int:
    from swiftdiff.teachers.entry import bundled_teachers, list_teachers, open_teacher, teacher_folder

    if args.key:
        teacher = open_teacher(args.home, args.key)
        details = teacher.manifest.as_dict()
        if args.json:
            print(json.dumps(details, indent=2))
        else:
            for name, value in details.items():
                print(f"{name:<18} {json.dumps(value) if isinstance(value, dict | list) else value}")
        return 0
    cached = list_teachers(args.home)
    shipped = [teacher for teacher in bundled_teachers() if teacher.key not in {t.key for t in cached}]
    if args.json:
        print(json.dumps([{**teacher.manifest.as_dict(), "where": where}
                          for where, teachers in (("cached", cached), ("bundled", shipped))
                          for teacher in teachers], indent=2))  # fmt: skip
        return 0
    if not cached:
        print(f"no cached teachers in {teacher_folder(args.home)}; build one with `swiftdiff-study teacher build`")
    if not cached and not shipped:
        return 0
    print(f"{'key':<18} {'dataset':<8} {'preset':<8} {'Acc_t (m)':<10} {'where':<8} created")
    for where, teachers in (("cached", cached), ("bundled", shipped)):
        for teacher in teachers:
            manifest = teacher.manifest
            print(f"{teacher.key:<18} {teacher.dataset:<8} {manifest.preset:<8} {teacher.acc_teacher:<10.4f} "
                  f"{where:<8} {manifest.created}")  # fmt: skip
    if shipped:
        print("bundled: shipped with swiftdiff; `teacher build` or `create` on the same inputs copies it into the "
              "home instead of training")
    return 0
