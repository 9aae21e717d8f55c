# The illustrative experiment (paper Section toy_experiment, appendix table "toy").
name: toy
seed: 0
data:
  kind: toy
  n_train: 3300
  n_test: 2000
  n_pool: 2000
model:
  x_dim: 2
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
  warmup_steps: 1500
  rbf_steps: 1500
