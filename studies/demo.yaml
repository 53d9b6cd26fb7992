# The embedded default: the synthetic dataset, the tiny preset, a balance study of 8 trials run by
# 2 workers on a 2-core CPU. The GP takes over after 3 random startup trials.
name: demo
dataset: h36m
preset: tiny
data: storage/data/synthetic      # generated on first use
case: balance
weights: {a: 15, b: 15, c: 1}
search_space:
  lr: {low: 1.0e-4, high: 1.0e-2, log: true}
  num_layers: {low: 2, high: 6}
  latent_dim: {low: 32, high: 128, step: 16}
training: {epochs: 30}            # stage-2 epochs per trial; the rest as the tiny preset
validation: {pairs: 128, acc_samples: 10}
timing: {samples: 50, runs: 10}
budget: {trials: 8, parallel: 2}
sampler: {n_startup_trials: 3, seed: 0}
heartbeat: {interval: 10, grace_period: 30, max_retry: 2}
