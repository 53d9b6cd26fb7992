"""Study specs: one YAML file names the dataset, the teacher, the search space, the case, the
weights, the validation size, the budget and the sampler. Validated on load; every problem is one
line naming the file and the field."""

from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import yaml

from swiftdiff.errors import SwiftDiffError
from swiftdiff.presets import PRECISIONS, PRESETS

# What each case asks Optuna to minimise: one value, or for pareto two (the trade-off is the user's).
OBJECTIVES = {"mse": ("mse",), "balance": ("balance",), "pareto": ("ratio_err", "inference_time_ms")}
CASES = tuple(OBJECTIVES)
SAMPLERS = ("GPSampler", "TPESampler", "RandomSampler")  # the product's GP, and the baselines it is measured against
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
class StudySpec:
    name: str
    dataset: str
    preset: str
    data: str | None
    case: str
    weights: dict[str, float]
    search_space: dict[str, Parameter]
    training: dict[str, float]
    validation: dict[str, int]
    timing: dict[str, int | str]
    budget: dict[str, int]
    sampler: dict[str, object]
    pruner: dict[str, object] | None
    teacher: dict[str, object]
    heartbeat: dict[str, int]
    source: str = field(default="", compare=False)

    @property
    def objectives(self) -> tuple[str, ...]:
        return OBJECTIVES[self.case]

    def with_case(self, case: str) -> "StudySpec":
        check_case(self.source, case, self.pruner)
        return replace(self, case=case)

    def to_dict(self) -> dict:
        out = asdict(self)
        out.pop("source")
        return out

    @property
    def trials(self) -> int:
        return self.budget["trials"]

    @property
    def max_failed(self) -> int:
        """Failed trials (training diverged or ran out of memory) after which the workers stop
        rather than search on: by default as many as the budget."""
        return self.budget.get("max_failed", self.trials)


_DEFAULTS = {
    "weights": {"a": 15.0, "b": 15.0, "c": 1.0},
    "training": {},
    "validation": {},
    "timing": {"samples": 50, "runs": 10, "precision": "float32"},
    "sampler": {"type": "GPSampler", "n_startup_trials": 10, "seed": 0, "deterministic_objective": False},
    "pruner": None,
    "teacher": {"checkpoint": None, "seed": 0},
    "heartbeat": {"interval": 30, "grace_period": 90, "max_retry": 2},
}
_REQUIRED = ("name", "dataset", "preset", "case", "search_space", "budget")
_SECTION_KEYS = {
    "weights": {"a": float, "b": float, "c": float},
    "training": {"epochs": int, "batch_size": int, "windows_per_epoch": int, "weight_decay": float, "dropout": float},
    "validation": {"pairs": int, "acc_samples": int},
    "timing": {"samples": int, "runs": int, "precision": str},
    "budget": {"trials": int, "parallel": int, "max_failed": int},
    "sampler": {"type": str, "n_startup_trials": int, "seed": int, "deterministic_objective": bool},
    "teacher": {"checkpoint": str, "seed": int},
    "heartbeat": {"interval": int, "grace_period": int, "max_retry": int},
}
_POSITIVE = {"training", "validation", "timing", "budget", "heartbeat"}
_NOT_POSITIVE = {"weight_decay", "dropout", "precision"}  # may be zero, or are not numbers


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


def _section(source: str, name: str, raw: object, allow_none: bool = False) -> dict:
    where = f"{source}: {name}"
    if raw is None and allow_none:
        return {}
    if not isinstance(raw, dict):
        raise SpecError(f"{where}: expected a mapping, got {type(raw).__name__}")
    allowed = _SECTION_KEYS[name]
    out = dict(_DEFAULTS.get(name) or {})
    for key, value in raw.items():
        if key not in allowed:
            raise SpecError(f"{where}.{key}: unknown field (allowed: {', '.join(allowed)})")
        if value is None and name == "teacher":
            out[key] = None
            continue
        out[key] = _typed(f"{where}.{key}", value, allowed[key])
        if key == "precision" and value not in PRECISIONS:
            raise SpecError(f"{where}.{key}: '{value}' is not one of {', '.join(PRECISIONS)}")
        if name in _POSITIVE and key not in _NOT_POSITIVE:
            check_positive(f"{where}.{key}", out[key])
    return out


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


def check_case(source: str, case: str, pruner: dict | None) -> None:
    if case not in CASES:
        raise SpecError(f"{source}: case: '{case}' does not exist (choose from: {', '.join(CASES)})")
    if len(OBJECTIVES[case]) > 1 and pruner is not None:
        raise SpecError(f"{source}: pruner: Optuna's pruners judge one objective, the {case} case has two; remove it")


def parse_spec(raw: object, source: str = "spec") -> StudySpec:
    if not isinstance(raw, dict):
        raise SpecError(f"{source}: expected a mapping of fields, got {type(raw).__name__}")
    allowed = set(_REQUIRED) | set(_DEFAULTS) | {"data"}
    for key in raw:
        if key not in allowed:
            raise SpecError(f"{source}: {key}: unknown field (allowed: {', '.join(sorted(allowed))})")
    for key in _REQUIRED:
        if key not in raw:
            raise SpecError(f"{source}: {key}: missing")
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
    if sampler["type"] not in SAMPLERS:
        raise SpecError(f"{source}: sampler.type: '{sampler['type']}' is not one of {', '.join(SAMPLERS)}")
    pruner = raw.get("pruner")
    if pruner is not None and (not isinstance(pruner, dict) or not isinstance(pruner.get("type"), str)):
        raise SpecError(f"{source}: pruner: expected a mapping with a type (an optuna.pruners class name)")
    check_case(source, case, pruner)
    data = raw.get("data")
    budget = _section(source, "budget", raw["budget"])
    for key in ("trials", "parallel"):
        if key not in budget:
            raise SpecError(f"{source}: budget.{key}: missing")
    return StudySpec(
        name=name, dataset=dataset, preset=preset,
        data=None if data is None else _typed(f"{source}: data", data, str),
        case=case,
        weights=_section(source, "weights", raw.get("weights", {})),
        search_space={key: _parameter(source, key, value) for key, value in space.items()},
        training=_section(source, "training", raw.get("training", {})),
        validation=_section(source, "validation", raw.get("validation", {})),
        timing=_section(source, "timing", raw.get("timing", {})),
        budget=budget,
        sampler=sampler,
        pruner=pruner,
        teacher=_section(source, "teacher", raw.get("teacher", {})),
        heartbeat=_section(source, "heartbeat", raw.get("heartbeat", {})),
        source=source,
    )  # fmt: skip


def load_spec(path: Path) -> StudySpec:
    if not path.is_file():
        raise SpecError(f"study spec not found: {path}")
    try:
        raw = yaml.safe_load(path.read_text())
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark else ""
        raise SpecError(f"{path}: not valid YAML{where} ({getattr(error, 'problem', error)})") from None
    return parse_spec(raw, str(path))


def spec_from_dict(raw: dict) -> StudySpec:
    """A spec as recorded on a study (already validated once)."""
    raw = dict(raw)
    raw["search_space"] = {
        key: {k: v for k, v in value.items() if v is not None} for key, value in raw["search_space"].items()
    }
    return parse_spec(raw, "the study's recorded spec")
