# The embedded default: the synthetic dataset, the tiny preset, a balance study of 8 trials run by
# 2 workers on a 2-core CPU. The first trial is the tiny preset's own student (2 x 256, lr 2e-2),
# two random ones follow, and the GP takes over after those 3.
name: demo
dataset: h36m
preset: tiny
# data: none given: the preset's synthetic dataset, generated in the home (--home) on first use
case: balance
weights: {a: 15, b: 15, c: 1}
search_space:
  lr: {low: 3.0e-3, high: 5.0e-2, log: true}   # a small MLP wants far more than the paper's; 5.5e-2 can explode
  num_layers: {low: 1, high: 4}
  latent_dim: {low: 64, high: 256, step: 32}
training: {epochs: 25}            # stage-2 epochs per trial (the tiny preset runs 80); batches of 32 as the preset
validation: {pairs: 128, acc_samples: 10}
timing: {samples: 50, runs: 10}
budget: {trials: 8, parallel: 2}
sampler: {n_startup_trials: 3, seed: 0, start_with_preset: true}
heartbeat: {interval: 10, grace_period: 30, max_retry: 2}
