# The image pendulum (paper Section pendulum_experiment, appendix table "pendulum"):
# stream-based active learning along geodesics between A1…A4 = 40°, 120°, 200°, 280°.
# The paper's table: 256 inputs, encoder 2 tanh FC × 512, decoder 10 residual × 128 with a
# sigmoid mean and RBF variance, lr 1e-4, K = 5, batch 32. Step counts are not in the paper
# (a 1000-step probe at lr 1e-4 had not started to learn: reconstruction MSE 0.0251 vs data
# variance 0.0259). Warm-up steps, measured on round 0 of seed 0 with this recipe (max MF / τ
# of A1→A2, A2→A3, A3→A4, A4→A1): 15 000 — 7.6, 14.9, 1.56, 14.1 (the arcs grow long and
# wiggle, A1→A2 cuts a bend); 7 500 — 1.53, 4.0, 1.49, 4.0; 5 000 — 1.38, 1.51, 0.89, 2.55. None
# shows the paper's "only the gap pairs above τ"; 5 000 comes nearest and is kept.
# The choices beyond the paper are those of configs/pendulum-quick.yaml (see its notes and
# docs/reports/pendulum.md): a PCA start, a fixed warm-up σ (0.9 for round 0, 0.8 for the
# retrainings), the RBF phase on the variance only, kernels as narrow as the arcs, τ the 99.9th
# percentile of MF over the training latents, five 600-frame demonstrations per request, frames
# at constant speed, each retraining warm-started from the last round's model, and geoal's
# `stretch` rule with references that follow the data in observation space too. Measured on
# this config (docs/reports/decisions.md, 5 seeds, float32, one thread, AVX-512 EPYC):
#   stream.decision stretch, stream.reference.false_alarm 0.01 — before/after 4/5 and 4/5; at
#       the quick config's 0.05 an in-range pair ties the longest reference curves' maxima
#       (1.00–1.01, smooth) on seeds 2 and 4 and round 0 fails there (replayed: before 3/5 at
#       0.02); the paper's `mf` on the same round-0 models: before 1/5 (a smooth in-range pair
#       at 1.3–2.5 τ on seeds 1, 2 and 4, seed 3's curled arc). Per random decision at 0.01 the
#       bars are not met: 3.7 % of smooth in-distribution pairs flagged (2α = 2 %), 65 of 75
#       round-0 gap pairs flagged. As shipped (two threads; `auto` trains bf16-mixed there):
#       before/after 4/5 and 5/5 (seed 3's A3A4 arc curls at round 0), 6–9 min per seed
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
  init: pca
  warmup_std: 0.9
  warm_warmup_std: 0.8
  warmup_steps: 5000
  rbf_phase: variance
  rbf_steps: 2000
  centre_refresh_every: 500
  warm_phases: both
calibration:
  threshold: quantile
  threshold_quantile: 0.999
stream:
  decision: stretch
  warm_start: true
  reference:
    max_observation_edge: 3.0
    false_alarm: 0.01
  rounds: 3
  demo_frames: 600
  demos_per_request: 5
