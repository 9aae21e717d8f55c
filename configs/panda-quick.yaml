# configs/panda.yaml scaled to finish in under 10 minutes on 2 CPU cores: 1000 + 500 training
# steps, at most 2 retrainings.
name: panda-quick
seed: 0
torch_threads: 2
data:
  kind: panda
  demos_per_target: 5
  rate_hz: 1000.0
model:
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
  # the pendulum's recipe: with the paper's (a learned warm-up σ, the joint RBF phase) training
  # failed, reconstruction MSE 0.088 vs data variance 0.065; with both of these it is 0.00097
  # (1000 + 100 steps, K = 5; each change alone not measured)
  warmup_std: 0.05
  rbf_phase: variance
  warmup_steps: 1000
  rbf_steps: 500
stream:
  rounds: 2
  demo_frames: 2001     # the transition: 2 s at 1 kHz
  frames: 200           # decoded configurations played back along the geodesic
  frame_spacing: latent # as the README's Panda report was measured (constant speed: issue 15)
