# The image pendulum (paper Section pendulum_experiment, appendix table "pendulum").
name: pendulum
seed: 0
flow: pendulum
data:
  kind: pendulum
  n_images: 15000
  pixel_noise: 0.05
model:
  x_dim: 256
  z_dim: 2
  encoder_hidden: 512
  encoder_layers: 2
  decoder: residual
  decoder_hidden: 128
  decoder_layers: 10
  mean_activation: sigmoid
train:
  lr: 1.0e-4
  batch_size: 32
  n_importance: 5
