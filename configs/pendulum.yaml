# The image pendulum (paper Section pendulum_experiment, appendix table "pendulum"):
# stream-based active learning along geodesics between A1…A4 = 40°, 120°, 200°, 280°.
# The paper's table: 256 inputs, encoder 2 tanh FC × 512, decoder 10 residual × 128 with a
# sigmoid mean and RBF variance, lr 1e-4, K = 5, batch 32; step counts are not in the paper.
# The training recipe and the decision are configs/pendulum-quick.yaml's (see its notes); this
# config differs in its false-alarm rate and its round-0 restarts. Measured on this config
# (docs/reports/decisions.md, sections "configs/pendulum.yaml under pendulum-quick's optimizer" and "… at a false-alarm rate
# of 1 %", 5 seeds, float32, one thread, AVX-512 EPYC):
#   train.lr 5e-4, train.batch_size 64, 1 000 + 500 steps — a deviation from the paper's lr 1e-4
#       and batch 32 (with 5 000 + 2 000 steps): at the paper's values round 0 folds the arcs,
#       60 of 150 random in-range geodesics jump > 10° per frame (this recipe: 5 of 150), and
#       `stretch` misses the per-decision bars there; batch 64 at lr 1e-4 folds as many (73),
#       lr 5e-4 at batch 32 folds fewer (9) and flags 5 % of the smooth pairs. The paper's
#       recipe: --set train.lr=1e-4 --set train.batch_size=32 --set train.warmup_steps=5000
#       --set train.rbf_steps=2000 --set stream.initial_restarts=1 (and --set stream.decision=mf
#       for the paper's rule)
#   stream.reference.false_alarm 0.01 — an in-range anchor pair runs a whole arc, as long as the
#       longest reference curves; at 0.05 it tied their maxima (1.00–1.01, smooth) on 2 of 5
#       seeds of the paper's recipe
#   stream.initial_restarts 3 — round 0 trained from three seeds, the one whose decisions err
#       least on 20 + 20 data-labelled check pairs kept (geoal.selection): at two torch threads
#       round 0 lets in-range geodesics cross to the other arc on 3 of 10 seeds (8–20 of 30
#       in-range pairs jump), and those models have the highest IWAE bound of their restarts,
#       so train.restarts would keep them; the check pairs pick an open restart on each
#   train.demo_repeats 3, stream.rounds 4 — as pendulum-quick; at 3 rounds seed 1 reaches the
#       limit with the A4→A1 join still jumping (67°), at 4 it stops smooth; a seed that stops
#       earlier trains exactly as at 3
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
  lr: 5.0e-4
  batch_size: 64
  n_importance: 5
  init: pca
  warmup_std: 0.9
  warm_warmup_std: 0.8
  warmup_steps: 1000
  rbf_phase: variance
  rbf_steps: 500
  centre_refresh_every: 500
  warm_phases: both
  demo_repeats: 3
calibration:
  threshold: quantile
  threshold_quantile: 0.999
stream:
  decision: stretch
  initial_restarts: 3
  warm_start: true
  reference:
    max_observation_edge: 3.0
    false_alarm: 0.01
  rounds: 4
  demo_frames: 600
  demos_per_request: 5
