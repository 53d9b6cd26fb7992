"""What optuna-dashboard shows of a study beyond its numbers: each trial's note (Optuna's notes, in
Markdown) telling its story — its architecture, who proposed it, how far it trained or where it
was pruned, its terms with their units, its latency — and the study's note with `launch`'s summary
and what the search earned. A note is written whole each time (the dashboard shows the latest)."""

from dataclasses import replace

from optuna.trial import FrozenTrial, TrialState

from swiftdiff.records import MEANINGS, TrialRecord, TrialTerms, read_trial


def _shown(name: str, value: float) -> str:
    """A term with its unit (seconds shown in ms) and its meaning (MEANINGS: "UNIT, meaning" or "meaning")."""
    meaning = MEANINGS.get(name, "")
    unit, _, words = meaning.partition(", ") if meaning.split(",")[0] in ("m", "s", "ms") else ("", "", meaning)
    if unit == "s":
        value, unit = 1e3 * value, "ms"
    return f"{name} **{value:.4g}{' ' + unit if unit else ''}**: {words}"


def trial_note(
    trial: FrozenTrial,
    *,
    metrics: tuple[str, ...],
    epochs: int,
    values: tuple[float, ...] | None = None,
    versus_preset: float | None = None,
) -> str:
    """The Markdown note of `trial` (its record as stored): `values` are what the search was told,
    one a metric, where the trial has not been told yet; `epochs` the full schedule's length;
    `versus_preset` where the preset's student completed after this trial had finished."""
    record = read_trial(trial)
    if versus_preset is not None:
        record = replace(record, versus_preset=versus_preset)
    metric = metrics[0]
    layers, width = trial.params.get("num_layers"), trial.params.get("latent_dim")
    lines = [f"### Trial {trial.number}: {layers} x {width}, lr {trial.params.get('lr', float('nan')):.3g}", ""]
    lines.append(f"- proposed by {record.proposed_by or 'the sampler'}" +
                 (f", a retry of trial {record.retry_of}" if record.retry_of is not None else ""))  # fmt: skip
    lines.append(f"- {_ending(trial, record, metrics, epochs, values)}")
    if record.terms is not None:
        terms = record.terms.as_dict()
        lines += [f"- {_shown(name, terms[name])}" for name in TrialTerms.NOTED]
        lines.append(f"- {record.terms.params:,} parameters, {record.terms.epochs_run} of {epochs} epochs trained")
    if record.latency is not None:
        latency = record.latency
        lines.append(f"- latency **{latency.latency_ms:.3g} ms** at quantile {latency.latency_quantile:g} against a "
                     f"budget of {record.latency_budget_ms:g} ms ({'met' if record.feasible else 'missed'}, "
                     f"{latency.latency_runtime})")  # fmt: skip
    if record.latency_entry:
        timed = "timed by this trial" if record.latency_timed_here else "from the study's latency table"
        lines.append(f"- its architecture's timing {timed} ({record.latency_entry})")
    if record.versus_preset is not None:
        lines.append(f"- {metric} minus the preset's own student's: **{record.versus_preset:+.4g}** (negative: better)")
    if record.worker:
        lines.append(f"- trained on {record.device} by {record.worker}")
    return "\n".join(lines) + "\n"


def notes_beside_preset(
    trials: list[FrozenTrial], preset_value: float, *, metrics: tuple[str, ...], epochs: int
) -> dict[int, str]:
    """The notes, by trial id, of the trained trials that completed before the preset's own student
    (a smaller neighbour trains faster), rewritten with their value minus the preset's
    `preset_value`: their record cannot change once finished, the dashboard's note can."""
    if len(metrics) > 1:
        return {}
    return {
        trial._trial_id: trial_note(trial, metrics=metrics, epochs=epochs, versus_preset=trial.value - preset_value)
        for trial in trials
        if trial.state == TrialState.COMPLETE
        and (record := read_trial(trial)).trained
        and not record.is_preset
        and record.versus_preset is None
    }


def _ending(
    trial: FrozenTrial, record: TrialRecord, metrics: tuple[str, ...], epochs: int, values: tuple[float, ...] | None
) -> str:  # fmt: skip
    if record.pruned_at_epoch is not None:
        estimate = trial.intermediate_values.get(record.pruned_at_epoch)
        said = f" (estimated {metrics[0]} {estimate:.4g})" if estimate is not None else ""
        return f"**pruned at epoch {record.pruned_at_epoch}** of {epochs}{said}: it was losing"
    for reason in (record.diverged, record.untrained, record.surplus, record.failure):
        if reason:
            return f"**no student**: {reason}"
    told = values if values else trial.values
    if not told or any(value is None or value != value for value in told):  # not told yet, or NaN: failed
        return "running" if not told else "no value"
    shown = ", ".join(f"{metric} **{value:.4g}**" for metric, value in zip(metrics, told, strict=False))
    if record.softened and record.objective:
        measured = ", ".join(f"{value:.4g}" for value in record.objective)
        return f"{shown} as the search was told: measured {measured}, {record.softened}"
    return shown


def study_note(summary: list[str]) -> str:
    """The study's note: `launch`'s summary (reading.run_summary), as Markdown."""
    head, *rest = summary
    return "\n".join([f"**{head}**", "", *(f"- {line.strip()}" for line in rest if line.strip())]) + "\n"
