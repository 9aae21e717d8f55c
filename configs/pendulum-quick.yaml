# The pendulum experiment of configs/pendulum.yaml scaled to finish in under 10 minutes on 2 CPU
# cores: lr 5e-4 and batch 64 instead of the paper's 1e-4 and 32, 1500 + 500 training steps,
# at most 2 retrainings. Everything else as configs/pendulum.yaml (see its notes).
name: pendulum-quick
seed: 0
torch_threads: 2
data:
  kind: pendulum
  n_images: 15000
  pixel_noise: 0.05
  anchors: [40, 120, 200, 280]   # A1…A4 in degrees (paper)
model:
  z_dim: 2
  encoder_hidden: 512
  encoder_layers: 2
  decoder: residual
  decoder_hidden: 128
  decoder_layers: 10
  mean_activation: sigmoid
  bandwidth: cluster_spread
  n_centres: 256
train:
  lr: 5.0e-4
  batch_size: 64
  n_importance: 5
  warmup_std: 0.4
  warmup_steps: 1500
  rbf_phase: variance
  rbf_steps: 500
  centre_refresh_every: 500
stream:
  rounds: 2
  demo_frames: 100
