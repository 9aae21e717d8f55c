# The Franka Panda arm (paper Section robot_experiment, appendix table "franka"), simulated in
# MuJoCo (geoal/data/panda.py): five reaching demonstrations per target at 1 kHz, a wall between
# the two targets, the transition demonstrated on request.
# The paper's table: 7 inputs (joint angles, scaled into [0.1, 0.9] by the joint limits so that
# a softplus mean can represent them), encoder 2 tanh FC × 512, decoder 10 residual × 64 with a
# softplus mean and RBF variance, lr 5e-4, K = 15, batch 150. Step counts are not in the paper.
name: panda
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
  warmup_steps: 3000
  rbf_steps: 1000
stream:
  rounds: 3
  demo_frames: 2001     # the transition: 2 s at 1 kHz
  frames: 200           # decoded configurations played back along the geodesic
  frame_spacing: latent # as the README's Panda report was measured (constant speed: issue 15)
