# configs/toy.yaml with the paper's future work (its conclusion): each round r ≥ 1 starts from
# round r-1's model and trains only the RBF phase (600 steps, everything trained jointly, the
# centres re-fitted on the new data) instead of retraining from scratch. Not the paper's
# protocol; measured against configs/toy.yaml in docs/reports/toy.md ("Warm start"). Rounds 0 are the
# same models as configs/toy.yaml's (same seeds).
name: toy-warm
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
  warm_start: true
