# The illustrative experiment (paper Section toy_experiment, appendix table "toy"): pool-based
# active learning, all five strategies, five seeds, k = 10 points per round, 7 rounds.
# `geoal run configs/toy.yaml` — about an hour on 2 CPU cores (docs/reports/toy.md).
name: toy
seed: 0
torch_threads: 2
data:
  kind: toy
  n_train: 3300
  n_test: 2000
  n_pool: 2000
model:
  z_dim: 2
  encoder_hidden: 512
  encoder_layers: 2
  decoder: mlp
  decoder_hidden: 512
  decoder_layers: 2
  mean_activation: softplus
train:
  lr: 2.0e-3
  batch_size: 150
  n_importance: 5
  warmup_steps: 600
  rbf_steps: 600
acquisition:
  strategies: [mf, max_entropy, random, max_loss, mf_diverse]
  seeds: [0, 1, 2, 3, 4]
  k: 10
  rounds: 7
