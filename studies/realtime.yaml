# The most accurate student whose prediction meets a robot's deadline on this machine: K = 10
# futures of one history, joints to joints on the runtime `predict` picks, with a p99 under 20 ms
# (a 50 Hz control loop). Each architecture's latency is measured once per host, in the host gate's
# exclusive hold (the study's latency table), before any student of it trains; one over the
# budget is not trained at all, and Optuna's GP models the latency as a constraint beside
# Ratio_err (eq. 11).
# On the synthetic default with the tiny preset, as the demo:
#   swiftdiff-study create --spec studies/realtime.yaml
#   swiftdiff-study launch --study realtime
# The space reaches the paper's 10 x 768, which 2 AVX2 cores could not run at K = 10 in 20 ms (the
# budget decides which students count there); 2 AVX-512 cores now do, in float32 (p99 16.4-16.7
# ms, `python -m benchmarks.realtime`, 2026-12-24). Latency depends on the machine: create the
# study where the robot's CPU is, or on the same model of CPU.
name: realtime
dataset: h36m
preset: tiny
# data: none given: the preset's synthetic dataset, generated in the home (--home) on first use
case: realtime
realtime: {budget_ms: 20, samples: 10, quantile: 0.99, runs: 200}
search_space:
  lr: {low: 3.0e-3, high: 5.0e-2, log: true}
  num_layers: {low: 1, high: 10}
  latent_dim: {low: 64, high: 1024, step: 64}
# training: none given: the tiny preset's whole stage 2 (80 epochs), cut short by successive halving
pruner: {type: SuccessiveHalvingPruner, min_resource: 24, reduction_factor: 2}
validation: {pairs: 128, acc_samples: 10}
timing: {samples: 10, runs: 10}   # Ratio_inf is recorded too, at the same K
budget: {trials: 12, parallel: 2}
sampler: {n_startup_trials: 4, seed: 0, start_with_preset: true}
heartbeat: {interval: 10, grace_period: 30, max_retry: 2}
