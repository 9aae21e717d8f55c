# The toy experiment scaled down for the demo: the paper's architecture, fewer steps.
name: toy-quick
seed: 0
data:
  kind: toy
model:
  x_dim: 2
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
