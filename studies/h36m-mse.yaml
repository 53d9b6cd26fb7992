# The paper's MSE case (eq. 10) on Human3.6M: 40 trials, 5 in parallel.
# Point data at the folder holding the real files (see docs/data.md); the teacher is built from
# teacher.checkpoint (an imported TransFusion) or trained by stage 0.
name: h36m-mse
dataset: h36m
preset: h36m
data: data/h36m
case: mse
weights: {a: 15, b: 15, c: 1}
search_space:
  lr: {low: 1.0e-4, high: 1.0e-3, log: true}
  num_layers: {low: 6, high: 12}
  latent_dim: {low: 256, high: 768}
training: {epochs: 4000, batch_size: 256, windows_per_epoch: 50000}
# Successive halving at the fraction of the schedule that ranks students like the full length on
# the tiny preset (epoch 56 of 80, judged by a moving average of the weights: Spearman 0.92-0.96 on
# two corpora, against -0.33 to 0.54 for the weights' own estimate there and at 20 %; RESULTS.md,
# "Stage-2 settings, 2026-12-24"); the best third of the trials runs all 4,000 epochs. Not yet
# measured at this preset's size.
pruner: {type: SuccessiveHalvingPruner, min_resource: 2800, reduction_factor: 3, moving_average: 0.998}
validation: {pairs: 1024, acc_samples: 50}
timing: {samples: 50, runs: 10}
budget: {trials: 40, parallel: 5}
sampler: {n_startup_trials: 10, seed: 0}
teacher: {checkpoint: null, seed: 0}
heartbeat: {interval: 60, grace_period: 180, max_retry: 2}
