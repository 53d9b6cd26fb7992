# The embedded default: the synthetic dataset, the tiny preset, a balance study of 3 trials run by
# 2 workers on a 2-core CPU. Every trial trains the tiny preset's whole stage-2 schedule (80 epochs:
# warm-up, then cosine) unless successive halving cuts it short: at epoch 24 a trial goes on only
# while it is the best half of those that reached epoch 24 (the first always does), again at 48.
# Those rungs rank students like the full length (Spearman 0.61 and 0.87 over 10 students; epoch
# 16 ranks them like chance: benchmarks/RESULTS.md, "Headroom").
# The trials are the tiny preset's own student (2 x 256, lr 2e-2, inside the space, not on its
# edge) and its two smaller neighbours (1 x 256 and 2 x 128: the full-length headroom table's
# faster students; with them the study's winner scored validation balance 0.363 +- 0.024 against
# 0.447 for the preset's best-validated seed at equal compute, benchmarks/RESULTS.md, "The
# preset's smaller neighbours"). The fourth trial the demo had, a random start, is gone: none
# of the 11 random starts of five 4-trial studies won on validation, and the last one ran alone
# for almost 5 of the demo's 11 minutes ("The demo's own wall clock with the neighbours"). A
# study copied from this spec with a larger `budget.trials` goes on with random starts until 3
# trials complete, then the GP (it models completed trials only).
name: demo
dataset: h36m
preset: tiny
# data: none given: the preset's synthetic dataset, generated in the home (--home) on first use
case: balance
weights: {a: 15, b: 15, c: 1}
search_space:
  lr: {low: 3.0e-3, high: 5.0e-2, log: true}   # a small MLP wants far more than the paper's; 5.5e-2 can explode
  num_layers: {low: 1, high: 4}
  latent_dim: {low: 64, high: 384, step: 64}   # 512 and 704 lost at full length, slower than the teacher
# training: none given: the tiny preset's stage 2, 80 epochs of 4,096 windows in batches of 32
pruner: {type: SuccessiveHalvingPruner, min_resource: 24, reduction_factor: 2}
validation: {pairs: 128, acc_samples: 10}
timing: {samples: 50, runs: 10}
budget: {trials: 3, parallel: 2}
sampler: {n_startup_trials: 3, seed: 0, start_with_preset: true, start_with_neighbours: true}
heartbeat: {interval: 10, grace_period: 30, max_retry: 2}
