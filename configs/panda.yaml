# The Franka Panda arm (paper Section robot_experiment, appendix table "franka").
name: panda
seed: 0
flow: panda
data:
  kind: panda
  demos_per_target: 5
  rate_hz: 1000.0
model:
  x_dim: 7
  z_dim: 2
  encoder_hidden: 512
  encoder_layers: 2
  decoder: residual
  decoder_hidden: 64
  decoder_layers: 10
  mean_activation: softplus
train:
  lr: 5.0e-4
  batch_size: 150
  n_importance: 15
