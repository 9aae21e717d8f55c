# The image pendulum (paper Section pendulum_experiment, appendix table "pendulum"):
# stream-based active learning along geodesics between A1…A4 = 40°, 120°, 200°, 280°.
# The paper's table: 256 inputs, encoder 2 tanh FC × 512, decoder 10 residual × 128 with a
# sigmoid mean and RBF variance, lr 1e-4, K = 5, batch 32. Step counts are not in the paper;
# at lr 1e-4 and batch 32 the warm-up is given 10× the quick config's steps (a 1000-step probe had
# not started to learn: reconstruction MSE 0.0251 vs data variance 0.0259).
# Three choices beyond the paper, each measured on this data (README, "Stream-based active
# learning: the pendulum"):
#   train.warmup_std 0.4   — a fixed warm-up σ; a learned one (→ 0.03) curls the arcs across
#                            each other, and geodesics then jump between the folds
#   train.rbf_phase variance — the joint RBF phase spread the latents ≈ ×10 and tangled the arcs
#   model.bandwidth cluster_spread, 256 centres — kernels as narrow as the arcs, so the MF rises
#                            in the gaps between them (the paper's rule gives kernels ~ the whole
#                            latent cloud, and the gaps between folds look like data)
name: pendulum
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
  lr: 1.0e-4
  batch_size: 32
  n_importance: 5
  warmup_std: 0.4
  warmup_steps: 15000
  rbf_phase: variance
  rbf_steps: 2000
  centre_refresh_every: 500
stream:
  rounds: 3
  demo_frames: 100
