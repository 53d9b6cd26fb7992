# A balance study on your own motion capture, as `data import` wrote it (the H36M layout):
#   swiftdiff-study data import SRC --out data/mocap --layout h36m
#   swiftdiff-study create --spec studies/mocap.yaml --data data/mocap
#   swiftdiff-study launch --study mocap -n 2
# Validation holds out what the import chose: 15 % of every training subject's clips, whole (on
# bandai1 it ranked 20 students as the test does at Spearman 0.91, one whole style at 0.65;
# benchmarks/RESULTS.md, "Validation splits", 2026-12-24); `validation: {subjects: [NAME]}` holds
# out whole subjects instead, `subjects: []` the tail of each training sequence.
name: mocap
dataset: h36m
preset: tiny                      # stages 0-1 train here: about 50 min on a quiet 2-core CPU, once per data set
data: data/mocap                  # the folder `data import --out` wrote; `create --data DIR` replaces it
case: balance
weights: {a: 15, b: 15, c: 1}
search_space:
  lr: {low: 3.0e-3, high: 5.0e-2, log: true}
  num_layers: {low: 1, high: 4}
  latent_dim: {low: 64, high: 384, step: 64}
# training: none given: the tiny preset's whole stage 2 (80 epochs, batches of 32), cut short at
# epoch 56 by successive halving when a trial is not among the best half there, judged by a moving
# average of its weights: on bandai1 the weights' own estimate ranks ten students (1 x 256 and
# 2 x 128, lr 0.003-0.05) against their full-length validation balance at 0.03 at epoch 24, 0.16 at
# 48, 0.54 at 56 (low learning rates lead mid-schedule and finish behind); the moving average at
# 0.81 at 48 and 0.96 at 56 (0.50 and 0.92 on the synthetic default; benchmarks/RESULTS.md,
# "Stage-2 settings, 2026-12-24")
pruner: {type: SuccessiveHalvingPruner, min_resource: 56, reduction_factor: 2, moving_average: 0.998}
validation: {pairs: 128, acc_samples: 10}
timing: {samples: 50, runs: 10}
budget: {trials: 8, parallel: 2}
# the preset's own student first, then its smaller neighbours (1 x 256, 2 x 128): on bandai1 the
# 1 x 256 validated better than the preset in 3 of 3 full-length runs (0.53-0.71 against 0.75-0.91)
# and won the first full-length neighbours study (benchmarks/RESULTS.md, "Neighbours on bandai1");
# then the GP: TPE as in BOHB (type: TPESampler) handed back the same students in three studies
# ("TPE as in BOHB after the preset and its neighbours")
sampler: {n_startup_trials: 3, seed: 0, start_with_preset: true, start_with_neighbours: true}
heartbeat: {interval: 10, grace_period: 30, max_retry: 2}
