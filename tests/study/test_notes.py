"""The notes optuna-dashboard shows: a trial's story (architecture, who proposed it, how it ended,
its terms with their units, its latency) and the study's summary, in Markdown."""

import optuna
from optuna.distributions import FloatDistribution, IntDistribution
from optuna.trial import TrialState, create_trial
from optuna_dashboard import get_note

from swiftdiff.records import Latency, Origin, TrialTerms, attributes
from swiftdiff.study.notes import notes_beside_preset, study_note, trial_note
from swiftdiff.study.storage import StorageSession

PARAMS = {"lr": 0.02, "num_layers": 2, "latent_dim": 256}
DISTRIBUTIONS = {"lr": FloatDistribution(1e-3, 1e-1, log=True), "num_layers": IntDistribution(1, 4),
                 "latent_dim": IntDistribution(64, 384)}  # fmt: skip
TERMS = TrialTerms(
    mse=18.3, ratio_err=0.0622, ade_b=0.5639, teacher_ade_b=0.5673, ratio_acc=-0.006, inference_time=0.008,
    inference_time_mean=0.0081, teacher_inference_time=0.0108, teacher_inference_time_mean=0.011, ratio_inf=-0.26,
    ratio_inf_mean=-0.26, timing_spread=0.02, timing_noisy=False, timing_ratios=(0.74,), params=104_000,
    epochs_run=80, final_loss=0.002,
)  # fmt: skip


def frozen(state: TrialState, value: float | None = None, intermediate: dict | None = None, **fields):
    trial = create_trial(state=state, value=value, params=PARAMS, distributions=DISTRIBUTIONS,
                         user_attrs=attributes(**fields), intermediate_values=intermediate or {})  # fmt: skip
    study = optuna.create_study()
    study.add_trial(trial)
    return study.trials[0]


def test_a_complete_trial_tells_its_terms_with_their_units():
    trial = frozen(TrialState.COMPLETE, 0.556, origin=Origin.PRESET, proposed_by="the tiny preset's own",
                   worker="host-a:12", device="cpu", terms=TERMS, versus_preset=0.0,
                   latency_entry="latency:host-a:cpu:2x256", latency_timed_here=True)  # fmt: skip
    note = trial_note(trial, metrics=("balance",), epochs=80)
    assert note.startswith("### Trial 0: 2 x 256, lr 0.02\n")
    assert "- proposed by the tiny preset's own\n" in note and "- balance **0.556**\n" in note
    assert "- ade_b **0.5639 m**: validation ADE-B" in note  # the unit, then the meaning
    assert "- inference_time **8 ms**: Time_s: the student predicting K futures" in note  # seconds shown in ms
    assert "- 104,000 parameters, 80 of 80 epochs trained" in note
    assert "timed by this trial (latency:host-a:cpu:2x256)" in note and "trained on cpu by host-a:12" in note


def test_a_pruned_trial_says_where_and_what_it_was_estimated_at():
    trial = frozen(TrialState.PRUNED, intermediate={8: 40.0, 24: 57.85}, origin=Origin.RANDOM_START,
                   proposed_by="random (startup)", pruned_at_epoch=24)  # fmt: skip
    note = trial_note(trial, metrics=("balance",), epochs=80)
    assert "- **pruned at epoch 24** of 80 (estimated balance 57.85): it was losing" in note
    assert "parameters" not in note  # no terms: it never finished


def test_a_realtime_trial_over_its_budget_says_so():
    latency = Latency(latency_ms=31.0, latency_p50_ms=25.0, latency_quantile=0.99, latency_runtime="onnx")
    trial = frozen(TrialState.COMPLETE, 9.9, latency=latency, latency_budget_ms=20.0, feasible=False,
                   untrained="over the latency budget: 31 ms at quantile 0.99 against 20 ms")  # fmt: skip
    note = trial_note(trial, metrics=("ratio_err",), epochs=80)
    assert "**no student**: over the latency budget" in note
    assert "latency **31 ms** at quantile 0.99 against a budget of 20 ms (missed, onnx)" in note


def test_the_study_note_is_the_run_summary():
    note = study_note(["study demo: 3 complete, 0 failed, 1 pruned of a budget of 4", "best: trial 0, value 0.6",
                       "  the preset's own student (trial 0) is the best"])  # fmt: skip
    assert note == ("**study demo: 3 complete, 0 failed, 1 pruned of a budget of 4**\n\n- best: trial 0, value 0.6\n"
                    "- the preset's own student (trial 0) is the best\n")  # fmt: skip


def test_a_value_the_search_saw_softened_is_told_beside_the_measured_one():
    trial = frozen(TrialState.COMPLETE, 0.47, terms=TERMS, objective=(0.99,),
                   softened="worse than holding the last pose: the search sees it squashed above that")  # fmt: skip
    note = trial_note(trial, metrics=("balance",), epochs=1)
    assert "- balance **0.47** as the search was told: measured 0.99, worse than holding the last pose" in note


def test_a_pareto_trial_tells_both_objectives():
    trial = frozen(TrialState.RUNNING, terms=TERMS, objective=(0.0622, 8.0))  # told once its note is written
    note = trial_note(trial, metrics=("ratio_err", "inference_time_ms"), epochs=80, values=(0.0622, 8.0))
    assert "- ratio_err **0.0622**, inference_time_ms **8**\n" in note


def test_trials_finished_before_the_preset_get_its_comparison_and_no_others():
    study = optuna.create_study()
    stories = [
        (TrialState.COMPLETE, 0.30, dict(origin=Origin.ENQUEUED, terms=TERMS)),  # before the preset: rewritten
        (TrialState.COMPLETE, 0.75, dict(origin=Origin.PRESET, terms=TERMS)),  # the preset itself
        (TrialState.COMPLETE, 0.50, dict(origin=Origin.SAMPLER, terms=TERMS, versus_preset=-0.25)),  # told already
        (TrialState.COMPLETE, 9.00, dict(origin=Origin.SAMPLER, diverged="loss NaN at epoch 3")),  # no student
        (TrialState.PRUNED, None, dict(origin=Origin.SAMPLER, pruned_at_epoch=56)),
    ]
    for state, value, fields in stories:
        study.add_trial(create_trial(state=state, value=value, params=PARAMS, distributions=DISTRIBUTIONS,
                                     user_attrs=attributes(**fields), intermediate_values={56: 1.0}))  # fmt: skip
    trials = study.trials
    notes = notes_beside_preset(trials, 0.75, metrics=("balance",), epochs=80)
    assert list(notes) == [trials[0]._trial_id]
    assert "- balance minus the preset's own student's: **-0.45** (negative: better)\n" in notes[trials[0]._trial_id]
    assert notes_beside_preset(trials, 0.75, metrics=("balance", "inference_time"), epochs=80) == {}


def test_a_finished_trials_note_is_written_anew_as_the_dashboard_reads_it(tmp_path):
    session = StorageSession(f"sqlite:///{tmp_path / 'notes.db'}")
    study = optuna.create_study(storage=session.storage)
    trial = study.ask()
    session.save_note(trial, "first, " + "x" * 3000 + "\n")  # longer than one attribute holds
    study.tell(trial, 0.3)
    session.save_finished_trial_note(study, trial._trial_id, "second\n")
    assert get_note(optuna.Trial(study, trial._trial_id)) == "second\n"
