"""Model sizes and training settings: the paper's (docs/method.md) for H36M and AMASS, and a tiny one
that runs the whole pipeline on a 2-core CPU in minutes on the synthetic dataset."""

import math
from dataclasses import asdict, dataclass, field, replace

from swiftdiff.errors import SwiftDiffError


@dataclass(frozen=True)
class TrainSettings:
    epochs: int
    lr: float
    batch_size: int = 256
    windows_per_epoch: int = 50_000
    weight_decay: float = 0.01  # AdamW's default
    warmup_fraction: float = 0.1  # linear warm-up over the first 10 % of epochs, then cosine annealing
    augment: bool = False
    grad_clip: float | None = None  # the largest global gradient norm a step takes; None: no clipping

    def recorded(self) -> dict:
        """The settings as cache keys and manifests hold them: a field at its 'off' default left out,
        so that adding such a field leaves every earlier key (and the bundled teachers) valid."""
        return {key: value for key, value in asdict(self).items() if not (key == "grad_clip" and value is None)}

    @property
    def steps_per_epoch(self) -> int:
        return math.ceil(self.windows_per_epoch / self.batch_size)

    def with_overrides(self, **changes: object) -> "TrainSettings":
        return replace(self, **{key: value for key, value in changes.items() if value is not None})


@dataclass(frozen=True)
class TimingSettings:
    """How a student's time is measured against the teacher's (eq. 13): every trial, `distill` and
    the benchmarks time with these unless a study's `timing` section says otherwise."""

    samples: int = 50  # K of the timed predictions
    runs: int = 10  # timed pairs (teacher, student) after warm-up, per round
    precision: str = "float32"
    threads: int | None = None  # CPU threads while timing; None: all cores (the other workers wait)


@dataclass(frozen=True)
class TeacherShape:
    """The TransFusion denoiser's sizes (models.TransFusionConfig less what the data gives)."""

    latent_dim: int
    num_layers: int
    num_heads: int
    ff_size: int
    dropout: float


@dataclass(frozen=True)
class StudentShape:
    """The SwiftDiff MLP's sizes (models.SwiftDiffConfig less what the data gives)."""

    num_layers: int
    latent_dim: int
    dropout: float = 0.0


@dataclass(frozen=True)
class Preset:
    name: str
    dataset: str  # 'h36m' or 'amass'
    teacher: TeacherShape
    teacher_steps: int  # S of the DDIM teacher
    teacher_training: TrainSettings
    stage1: TrainSettings
    student: StudentShape  # the preset's own student
    stage2: TrainSettings
    validation_pairs: int  # M of eq. 10-11
    acc_samples: int  # K of the best-of-K ADE in eq. 12
    cond_drop: float = 0.2  # reference mod_train = 0.8
    ema_decay: float = 0.995
    eval_samples: int = 50  # K of the test tables
    synthetic_data: str | None = None  # the synthetic dataset it generates if absent, a folder in the home
    notes: tuple[str, ...] = field(default=())
    smoke_test: bool = False  # learns nothing: its numbers say the pipeline runs, not how well

    def warning(self) -> str | None:
        """The line to show wherever the preset trains or is reported, where it is a smoke test."""
        if not self.smoke_test:
            return None
        return (f"preset '{self.name}' is a smoke test that learns nothing (every stage in seconds); "
                "its numbers only show that the pipeline runs: use --preset tiny or larger to learn")  # fmt: skip


# The paper does not give the teacher's own training schedule; these follow the TransFusion
# reference's scale. The usual route to a paper-size teacher is `teacher import` of the authors' file.
H36M = Preset(
    name="h36m",
    dataset="h36m",
    teacher=TeacherShape(latent_dim=512, num_layers=9, num_heads=8, ff_size=1024, dropout=0.2),
    teacher_steps=20,
    teacher_training=TrainSettings(epochs=1000, lr=3e-4, augment=True),
    stage1=TrainSettings(epochs=2000, lr=3e-4),
    student=StudentShape(num_layers=10, latent_dim=768, dropout=0.0),
    stage2=TrainSettings(epochs=4000, lr=6.65e-4),
    validation_pairs=1024,
    acc_samples=50,
    notes=("teacher training schedule: not in the paper",),
)
AMASS = Preset(
    name="amass",
    dataset="amass",
    teacher=TeacherShape(latent_dim=512, num_layers=13, num_heads=8, ff_size=1024, dropout=0.2),
    teacher_steps=50,
    teacher_training=TrainSettings(epochs=1000, lr=3e-4, augment=True),
    stage1=TrainSettings(epochs=4000, lr=1.5e-4),
    student=StudentShape(num_layers=10, latent_dim=896, dropout=0.0),
    stage2=TrainSettings(epochs=4000, lr=8.34e-4),
    validation_pairs=1024,
    acc_samples=50,
    notes=("teacher training schedule: not in the paper",),
)
TINY = Preset(
    name="tiny",
    dataset="h36m",
    teacher=TeacherShape(latent_dim=128, num_layers=3, num_heads=4, ff_size=256, dropout=0.0),
    teacher_steps=20,
    teacher_training=TrainSettings(epochs=80, lr=2e-3, batch_size=256, windows_per_epoch=25_600),
    stage1=TrainSettings(epochs=250, lr=1e-3, batch_size=64, windows_per_epoch=1024),
    # Dropout 0.0, not the reference's 0.2: at 0.2 (seed 0) the synthetic validation balance was 1.351 against
    # 0.393-0.744 at 0.0 (3 seeds; validation ADE-B 0.586 against 0.562-0.567); on bandai1 0.961 against
    # 0.875-0.985, within the seeds' spread (validation ADE-B 0.682 against 0.693-0.698). RESULTS.md, 2026-12-18.
    student=StudentShape(num_layers=2, latent_dim=256, dropout=0.0),
    # Small batches: 4x the steps. lr 2e-2 with the gradient norm clipped at 1.0 converged in 3 of 3 seeds on
    # the synthetic default and on bandai1, where lr 4e-2 unclipped diverged in 2 of 3 on bandai1; on the
    # synthetic validation split it scored 0.393 against 0.487 (benchmarks/RESULTS.md, "Stage-2 settings").
    stage2=TrainSettings(epochs=80, lr=2e-2, batch_size=32, windows_per_epoch=4096, grad_clip=1.0),
    validation_pairs=128,
    acc_samples=10,
    eval_samples=50,
    synthetic_data="data/synthetic",
)

_SECONDS = TrainSettings(epochs=1, lr=1e-3, batch_size=16, windows_per_epoch=32)
MICRO = replace(
    TINY,
    name="micro",
    teacher=TeacherShape(latent_dim=16, num_layers=1, num_heads=2, ff_size=32, dropout=0.0),
    teacher_steps=5,
    teacher_training=replace(_SECONDS, augment=True),
    stage1=_SECONDS,
    stage2=_SECONDS,
    student=StudentShape(num_layers=1, latent_dim=16, dropout=0.0),
    validation_pairs=16,
    acc_samples=2,
    eval_samples=4,
    notes=("every stage in seconds, learning nothing: for smoke runs, tests and benchmarks of the service",),
    smoke_test=True,
)

PRESETS = {preset.name: preset for preset in (TINY, H36M, AMASS, MICRO)}


def get_preset(name: str) -> Preset:
    try:
        return PRESETS[name]
    except KeyError:
        raise SwiftDiffError(f"unknown preset '{name}' (choose from: {', '.join(PRESETS)})") from None
