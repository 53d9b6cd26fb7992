# The embedded default: the synthetic dataset, the tiny preset, a balance study of 8 trials run by
# 2 workers on a 2-core CPU. The GP takes over after 3 random startup trials.
name: demo
dataset: h36m
preset: tiny
data: storage/data/synthetic      # generated on first use
case: balance
weights: {a: 15, b: 15, c: 1}
search_space:
  lr: {low: 1.0e-3, high: 1.0e-1, log: true}   # a small MLP wants far more than the paper's range
  num_layers: {low: 1, high: 4}
  latent_dim: {low: 64, high: 256, step: 32}
training: {epochs: 20}            # stage-2 epochs per trial (the tiny preset runs 80); the rest as the preset
validation: {pairs: 128, acc_samples: 10}
timing: {samples: 50, runs: 10}
budget: {trials: 8, parallel: 2}
sampler: {n_startup_trials: 3, seed: 0}
heartbeat: {interval: 10, grace_period: 30, max_retry: 2}
