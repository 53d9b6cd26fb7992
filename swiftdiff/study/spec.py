"""Study specs: one YAML file names the dataset, the teacher, the search space, the case, the
weights, the validation size, the budget and the sampler. Validated on load; every problem is one
line naming the file and the field."""

import math
from dataclasses import MISSING, asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import get_type_hints

from swiftdiff.device import PRECISIONS
from swiftdiff.errors import SwiftDiffError
from swiftdiff.files import read_yaml
from swiftdiff.objectives import Weights
from swiftdiff.presets import PRESETS, TimingSettings
from swiftdiff.records import SAMPLERS

# What each case asks Optuna to minimise: one value, or for pareto two (the trade-off is the user's);
# realtime minimises Ratio_err under the constraint that the prediction meets its deadline.
OBJECTIVES = {"mse": ("mse",), "balance": ("balance",), "pareto": ("ratio_err", "inference_time_ms"),
              "realtime": ("ratio_err",)}  # fmt: skip
CASES = tuple(OBJECTIVES)


def preset_label(preset: str) -> str:
    """The proposed_by of the trial `start_with_preset` enqueues."""
    return f"the {preset} preset's own"

PARAMETERS = {"lr": float, "num_layers": int, "latent_dim": int}


class SpecError(SwiftDiffError):
    """A study spec that is malformed or inconsistent."""


@dataclass(frozen=True)
class Parameter:
    low: float
    high: float
    log: bool = False
    step: int | None = None


@dataclass(frozen=True)
class Training:
    """Stage-2 settings replacing the preset's (None: the preset's)."""

    epochs: int | None = None
    batch_size: int | None = None
    windows_per_epoch: int | None = None
    weight_decay: float | None = None
    grad_clip: float | None = None
    dropout: float | None = None
    seed: int | None = None  # one training seed for every trial (common random numbers); None: one per trial

    def overrides(self) -> dict[str, float]:
        """The `TrainSettings` fields given (dropout is the model's, seed the trial's, not the schedule's)."""
        return {key: value for key, value in asdict(self).items()
                if value is not None and key not in ("dropout", "seed")}  # fmt: skip


@dataclass(frozen=True)
class Validation:
    """M and K of eq. 10-12 replacing the preset's (None: the preset's), which make the study's own
    validation set from its teacher (swiftdiff/teachers/validation.py), and the share of the training
    data held out for validation, part of the teacher's key."""

    pairs: int | None = None
    acc_samples: int | None = None
    fraction: float | None = None  # the tail split's share where no subject is held out; None: the import's, else 0.1
    subjects: tuple[str, ...] | None = None  # held out whole; None: the import's choice; (): the tail split


@dataclass(frozen=True)
class Realtime:
    """The realtime case's deadline: the `quantile` of the whole prediction's time (joints to joints,
    K = `samples` futures of one history, on the runtime `predict` picks) must stay under `budget_ms`."""

    budget_ms: float = 20.0
    samples: int = 10
    quantile: float = 0.99
    runs: int = 200  # timed predictions; a p99 needs a hundred or more


@dataclass(frozen=True)
class Budget:
    trials: int
    parallel: int
    max_failed: int | None = None  # None: as many as the budget


@dataclass(frozen=True)
class SamplerSettings:
    type: str = "GPSampler"
    n_startup_trials: int = 10
    seed: int = 0
    deterministic_objective: bool = False
    consider_pruned_trials: bool = False  # the GP counts a pruned trial at its last rung's value
    start_with_preset: bool = False  # the first trial is the preset's own student and learning rate
    start_with_neighbours: bool = False  # then its smaller neighbours: one layer fewer, half as wide


@dataclass(frozen=True)
class TeacherSettings:
    checkpoint: str | None = None  # an S-step teacher checkpoint to start from; None: stage 0 trains one
    seed: int = 0


@dataclass(frozen=True)
class Heartbeat:
    interval: int = 30
    grace_period: int = 90
    max_retry: int = 2


@dataclass(frozen=True)
class StudySpec:
    name: str
    dataset: str
    preset: str
    data: str | None
    case: str
    weights: Weights
    search_space: dict[str, Parameter]
    training: Training
    validation: Validation
    timing: TimingSettings
    budget: Budget
    sampler: SamplerSettings
    pruner: dict[str, object] | None
    teacher: TeacherSettings
    heartbeat: Heartbeat
    realtime: Realtime = Realtime()
    source: str = field(default="", compare=False)

    @property
    def objectives(self) -> tuple[str, ...]:
        return OBJECTIVES[self.case]

    def preset_params(self) -> dict[str, float]:
        """The preset's student and stage-2 learning rate as search parameters."""
        preset = PRESETS[self.preset]
        return {"lr": preset.stage2.lr, "num_layers": preset.student.num_layers,
                "latent_dim": preset.student.latent_dim}  # fmt: skip

    def with_case(self, case: str) -> "StudySpec":
        check_case(self.source, case, self.pruner)
        return replace(self, case=case)

    def to_dict(self) -> dict:
        out = asdict(self)
        out.pop("source")
        return out

    @property
    def trials(self) -> int:
        return self.budget.trials

    @property
    def pruner_settings(self) -> dict[str, object]:
        """The pruner's own settings: its optuna.pruners class's arguments, `type` and
        `moving_average` (ours) left out."""
        return {name: value for name, value in (self.pruner or {}).items() if name not in PRUNER_KEYS}

    @property
    def rung_average_decay(self) -> float | None:
        """`pruner.moving_average`: the decay a step of the moving average of the weights whose
        estimate the pruner judges at each rung; None: the weights themselves."""
        return (self.pruner or {}).get("moving_average")

    @property
    def max_failed(self) -> int:
        """Failed trials (training diverged or ran out of memory) after which the workers stop
        rather than search on: by default as many as the budget."""
        return self.trials if self.budget.max_failed is None else self.budget.max_failed


SECTIONS = {
    "weights": Weights, "training": Training, "validation": Validation, "timing": TimingSettings, "budget": Budget,
    "sampler": SamplerSettings, "teacher": TeacherSettings, "heartbeat": Heartbeat, "realtime": Realtime,
}  # fmt: skip
_REQUIRED = ("name", "dataset", "preset", "case", "search_space", "budget")
_OPTIONAL = (*(name for name in SECTIONS if name != "budget"), "pruner", "data")
_POSITIVE = {"training", "validation", "timing", "budget", "heartbeat", "realtime"}
_NOT_POSITIVE = {"weight_decay", "dropout", "precision", "subjects", "seed"}  # may be zero, or are not numbers


def check_positive(where: str, value: float | None) -> None:
    """The rule for sizes, counts and rates, for a spec's fields and the command line's overrides
    alike (None: not given)."""
    if value is not None and value <= 0:
        raise SpecError(f"{where}: must be positive, got {value}")


def _typed(where: str, value: object, kind: type) -> object:
    if kind is float and isinstance(value, int | float) and not isinstance(value, bool):
        return float(value)
    if kind is not float and isinstance(value, kind) and not (kind is int and isinstance(value, bool)):
        return value
    raise SpecError(f"{where}: expected {kind.__name__}, got {type(value).__name__} ({value!r})")


def _section(source: str, name: str, raw: object) -> object:
    """The section `name` of a spec as its dataclass: the fields given, typed and checked, the
    others at their defaults."""
    where = f"{source}: {name}"
    if not isinstance(raw, dict):
        raise SpecError(f"{where}: expected a mapping, got {type(raw).__name__}")
    section = SECTIONS[name]
    hints = get_type_hints(section)
    kinds = {f.name: _field_kind(hints[f.name]) for f in fields(section)}
    values = {}
    for key, value in raw.items():
        if key not in kinds:
            raise SpecError(f"{where}.{key}: unknown field (allowed: {', '.join(kinds)})")
        if value is None and type(None) in getattr(hints[key], "__args__", ()):
            values[key] = None
            continue
        if key == "subjects":
            values[key] = _names(f"{where}.{key}", value)
            continue
        values[key] = _typed(f"{where}.{key}", value, kinds[key])
        if key == "precision" and value not in PRECISIONS:
            raise SpecError(f"{where}.{key}: '{value}' is not one of {', '.join(PRECISIONS)}")
        if name in _POSITIVE and key not in _NOT_POSITIVE:
            check_positive(f"{where}.{key}", values[key])
        if key == "fraction" and values[key] >= 1:
            raise SpecError(f"{where}.{key}: a share of the training data, below 1; got {value}")
        if key == "seed" and values[key] < 0:
            raise SpecError(f"{where}.{key}: a seed is 0 or more; got {value}")
        if key == "quantile" and values[key] >= 1:
            raise SpecError(f"{where}.{key}: a quantile below 1 (0.99 for p99); got {value}")
    return section(**values)


def _names(where: str, value: object) -> tuple[str, ...]:
    if not isinstance(value, list | tuple) or not all(isinstance(name, str) and name for name in value):
        raise SpecError(f"{where}: expected a list of subject names ([] for the tail split), got {value!r}")
    return tuple(value)


def missing_fields(raw: dict) -> list[str]:
    """Every required field a spec lacks, its sections' included, so a new user hears of all at once."""
    missing = [key for key in _REQUIRED if key not in raw]
    for name, section in SECTIONS.items():
        given = raw.get(name, {})
        if isinstance(given, dict):
            missing += [f"{name}.{f.name}" for f in fields(section) if f.default is MISSING and f.name not in given]
    return missing


def _field_kind(hint: object) -> type:
    """int for `int` and `int | None`."""
    return next(arg for arg in getattr(hint, "__args__", (hint,)) if arg is not type(None))


def _parameter(source: str, name: str, raw: object) -> Parameter:
    where = f"{source}: search_space.{name}"
    if not isinstance(raw, dict):
        raise SpecError(f"{where}: expected a mapping with low and high")
    unknown = set(raw) - {"low", "high", "log", "step"}
    if unknown:
        raise SpecError(f"{where}.{sorted(unknown)[0]}: unknown field (allowed: low, high, log, step)")
    if "low" not in raw or "high" not in raw:
        raise SpecError(f"{where}: needs both low and high")
    kind = PARAMETERS[name]
    low, high = _typed(f"{where}.low", raw["low"], kind), _typed(f"{where}.high", raw["high"], kind)
    log = _typed(f"{where}.log", raw.get("log", False), bool)
    step = raw.get("step")
    if low >= high:
        raise SpecError(f"{where}: low ({low}) must be below high ({high})")
    if log and low <= 0:
        raise SpecError(f"{where}: a log scale needs low > 0, got {low}")
    if step is not None:
        if kind is float:
            raise SpecError(f"{where}.step: only integer parameters take a step")
        step = _typed(f"{where}.step", step, int)
        if step <= 0 or (high - low) % step:
            raise SpecError(f"{where}.step: {step} must be positive and divide high - low ({high - low})")
        if log and step != 1:
            raise SpecError(f"{where}: a log scale takes no step other than 1")
    return Parameter(low=low, high=high, log=log, step=step if kind is int else None)


def check_in_space(spec: StudySpec, params: dict[str, float], where: str) -> None:
    """Parameters a trial can be enqueued with: each inside its range, on its step."""
    for name, value in params.items():
        p = spec.search_space[name]
        off_step = p.step is not None and (value - p.low) % p.step
        if not p.low <= value <= p.high or off_step:
            raise SpecError(f"{where}: the preset's {name} {value:g} lies outside search_space.{name}")


# Pruners that judge trials at rungs from `min_resource` epochs on: Optuna's default (`auto`, or 1)
# judges them inside the warm-up, while the learning rate still rises and the loss spikes (74x its
# best at the end of the tiny preset's). Past it, the rung is chosen on how it ranks students
# against the full length (benchmarks/RESULTS.md, "Headroom": architectures at one learning rate,
# epoch 16 of 80 like chance, 48 well; "Stage-2 settings, 2026-12-24": across learning rates, 56
# with `moving_average`).
RUNG_PRUNERS = ("SuccessiveHalvingPruner", "HyperbandPruner")
PRUNER_KEYS = ("type", "moving_average")  # the pruner section's keys that are not its class's arguments


def warmup_epochs(preset: str, training: Training) -> int:
    """The epochs of stage 2's linear warm-up with these settings."""
    stage2 = PRESETS[preset].stage2.with_overrides(**training.overrides())
    return math.ceil(stage2.warmup_fraction * stage2.epochs)


def check_pruner(source: str, pruner: dict | None, preset: str, training: Training) -> None:
    """An optuna.pruners class that takes these settings; a rung pruner's first rung past the warm-up."""
    if pruner is None:
        return
    import optuna  # here, not above: the commands that read no pruner start without it

    settings = {name: value for name, value in pruner.items() if name not in PRUNER_KEYS}
    average = pruner.get("moving_average")
    if average is not None and (isinstance(average, bool) or not isinstance(average, float) or not 0 < average < 1):
        raise SpecError(f"{source}: pruner.moving_average: the decay a step of the weights' moving average, "
                        f"a number between 0 and 1 (e.g. 0.998), got {average!r}")  # fmt: skip
    known = sorted(name for name, value in vars(optuna.pruners).items() if isinstance(value, type)
                   and issubclass(value, optuna.pruners.BasePruner) and name != "BasePruner")  # fmt: skip
    if pruner["type"] not in known:
        raise SpecError(f"{source}: pruner.type: '{pruner['type']}' is not an optuna.pruners class "
                        f"(choose from: {', '.join(known)})")  # fmt: skip
    try:
        getattr(optuna.pruners, pruner["type"])(**settings)
    except (TypeError, ValueError) as error:
        raise SpecError(f"{source}: pruner: {pruner['type']}: {error}") from None
    if pruner["type"] not in RUNG_PRUNERS:
        return
    first = pruner.get("min_resource")
    warmup = warmup_epochs(preset, training)
    if not isinstance(first, int) or isinstance(first, bool) or first <= warmup:
        raise SpecError(
            f"{source}: pruner.min_resource: the first rung must lie past stage 2's warm-up ({warmup} epochs), "
            f"while the learning rate still rises; give an epoch count above {warmup}, got {first!r}"
        )


def check_case(source: str, case: str, pruner: dict | None) -> None:
    if case not in CASES:
        raise SpecError(f"{source}: case: '{case}' does not exist (choose from: {', '.join(CASES)})")
    if len(OBJECTIVES[case]) > 1 and pruner is not None:
        raise SpecError(f"{source}: pruner: Optuna's pruners judge one objective, the {case} case has two; remove it")


def parse_spec(raw: object, source: str = "spec") -> StudySpec:
    if not isinstance(raw, dict):
        raise SpecError(f"{source}: expected a mapping of fields, got {type(raw).__name__}")
    allowed = set(_REQUIRED) | set(_OPTIONAL)
    for key in raw:
        if key not in allowed:
            raise SpecError(f"{source}: {key}: unknown field (allowed: {', '.join(sorted(allowed))})")
    missing = missing_fields(raw)
    if missing:
        raise SpecError(f"{source}: missing {'field' if len(missing) == 1 else 'fields'}: {', '.join(missing)}")
    name = _typed(f"{source}: name", raw["name"], str)
    dataset = _typed(f"{source}: dataset", raw["dataset"], str)
    if dataset not in ("h36m", "amass"):
        raise SpecError(f"{source}: dataset: '{dataset}' does not exist (choose from: h36m, amass)")
    preset = _typed(f"{source}: preset", raw["preset"], str)
    if preset not in PRESETS:
        raise SpecError(f"{source}: preset: '{preset}' does not exist (choose from: {', '.join(PRESETS)})")
    if PRESETS[preset].dataset != dataset:
        raise SpecError(f"{source}: preset: '{preset}' is for {PRESETS[preset].dataset}, not {dataset}")
    case = _typed(f"{source}: case", raw["case"], str)
    space = raw["search_space"]
    if not isinstance(space, dict) or set(space) != set(PARAMETERS):
        found = ", ".join(space) if isinstance(space, dict) else type(space).__name__
        raise SpecError(f"{source}: search_space: needs exactly {', '.join(PARAMETERS)} (found: {found})")
    sampler = _section(source, "sampler", raw.get("sampler", {}))
    if sampler.type not in SAMPLERS:
        raise SpecError(f"{source}: sampler.type: '{sampler.type}' is not one of {', '.join(SAMPLERS)}")
    pruner = raw.get("pruner")
    if pruner is not None and (not isinstance(pruner, dict) or not isinstance(pruner.get("type"), str)):
        raise SpecError(f"{source}: pruner: expected a mapping with a type (an optuna.pruners class name)")
    check_case(source, case, pruner)
    training = _section(source, "training", raw.get("training", {}))
    check_pruner(source, pruner, preset, training)
    data = raw.get("data")
    budget = _section(source, "budget", raw["budget"])
    spec = StudySpec(
        name=name, dataset=dataset, preset=preset,
        data=None if data is None else _typed(f"{source}: data", data, str),
        case=case,
        weights=_section(source, "weights", raw.get("weights", {})),
        search_space={key: _parameter(source, key, value) for key, value in space.items()},
        training=training,
        validation=_section(source, "validation", raw.get("validation", {})),
        timing=_section(source, "timing", raw.get("timing", {})),
        budget=budget,
        sampler=sampler,
        pruner=pruner,
        teacher=_section(source, "teacher", raw.get("teacher", {})),
        heartbeat=_section(source, "heartbeat", raw.get("heartbeat", {})),
        realtime=_section(source, "realtime", raw.get("realtime", {})),
        source=source,
    )  # fmt: skip
    if sampler.start_with_preset:
        check_in_space(spec, spec.preset_params(), f"{source}: sampler.start_with_preset")
    return spec


def load_spec(path: Path) -> StudySpec:
    return parse_spec(read_yaml(path, "study spec", SpecError), str(path))


def spec_from_dict(raw: dict) -> StudySpec:
    """A spec as recorded on a study (already validated once)."""
    raw = dict(raw)
    raw["search_space"] = {
        key: {k: v for k, v in value.items() if v is not None} for key, value in raw["search_space"].items()
    }
    return parse_spec(raw, "the study's recorded spec")
