# The pendulum experiment (paper Section pendulum_experiment) in under 8 minutes on 2 CPU cores:
# lr 5e-4 and batch 64 instead of the paper's 1e-4 and 32, 1 000 + 500 training steps, at most
# 4 retrainings. The choices beyond the paper, each a config field with its measured effect
# (docs/reports/pendulum.md and docs/reports/decisions.md; 5 seeds of this config):
#   train.warmup_steps 1000 — with 1 500, each arc grew into a hairpin on 3 of 5 seeds in
#       float32 and the in-range geodesic cut across its mouth (seed 0 A1→A2: 90° in one frame);
#       with 1 000 every in-range pair followed its arc (4–7° per frame) on 5 of 5 seeds
#   stream.decision stretch — geoal's curve-level rule: the before-pattern on 5 of 5 seeds at
#       round 0 against 4 of 5 under the paper's mf, which missed seed 0's A2→A3 cross-fade
#       (a 45° jump at 0.29 τ; the stretch along it was 1.5× its threshold)
#   train.init pca, a fixed warm-up σ — the encoder starts on the images' principal plane,
#       which is already the paper's ring of two arcs, and a larger fixed warm-up σ keeps the
#       arcs short; a random start curled each arc (σ 0.4: A1→A2 cut across a curl, 40° jump)
#       and σ ≥ 0.7 from a random start collapsed the posterior (reconstruction MSE = data
#       variance)
#   train.warmup_std 0.9, train.warm_warmup_std 0.8 — round 0 warms up at σ 0.9, the warm-started
#       retrainings at 0.8 (one thread, AVX-512 EPYC, 5 seeds): before/after 5/5 and 3/5 in
#       float32, 3/5 and 3/5 in bf16-mixed, against 3/5 and 3/5, 3/5 and 1/5 with 0.8 throughout
#       (at 0.8 an in-range geodesic cut a curled arc at round 0 on 2 seeds); 0.9 throughout kept
#       round 0 right but left a jump at the A4→A1 join on 5 of 5 (after 0/5); every run of
#       0.9 / 0.8 ends smooth by the oracle, the failures are a smooth pair flagged at the last
#       round
#   train.rbf_phase variance — the joint RBF phase spread the latents ≈ ×10 and tangled the arcs
#   model.bandwidth cluster_spread, 256 centres — kernels as narrow as the arcs
#   calibration.threshold quantile 0.999 — the decision is the maximum of 1 024 MF samples along
#       a geodesic; mean + std is near the data's 88th percentile, so geodesics along the arcs
#       exceeded it (round 0: A1→A2 and A3→A4 at 1.5–5.2 × mean + std on 5 of 5 seeds). Over all
#       training latents, demonstrations included, as the paper (threshold_data: initial moved
#       the ratios by 0.8–1.9×, measured on 30 round models, without a clear gain)
#   stream.demos_per_request 5, demo_frames 600 — a 100-frame minimum-jerk demonstration puts
#       ≈ 30 images into the 30° gap it crosses, against ≈ 1 500 per 30° of data; the retrained
#       latent then squeezes the gap and the decoded movement still jumps (3 × 300: 12–49° after
#       3 retrainings on 5 of 5 seeds)
#   stream.warm_start, train.warm_phases both — each retraining starts from the last round's
#       model (its warm-up, then a new RBF head) instead of from scratch: the after-pattern on 1 of
#       5 seeds at 2 torch threads and 3 of 5 at one, against 0 of 5 and 0 of 5 from scratch, and
#       never worse paired by seed; from scratch a retraining undid earlier rounds (6° → 62°)
#   stream.reference.max_observation_edge 3 — reference paths follow the data in observation
#       space too: a warm-started retraining that folded the latent (seed 0 round 2, bf16-mixed:
#       101°, 151°, 69° jumps) had raised the stretch threshold 5× and the loop stopped with them
#       unflagged; with it, misses of > 10° jumps 6 of 27 → 3 of 29 (those left at 10–12°),
#       smooth in-distribution pairs flagged 8 of 45 → 10 of 47, before/after 3/5 and 1/5 either
#       way on seeds 0–4 (docs/reports/decisions.md)
#   stream.rounds 4 — at 3, float32 seed 4 reaches the limit with a smooth A2A3 flagged (1.71,
#       4°); at 4 it stops by itself with every pair ≤ 9°: after 4/5 in float32 against 3/5 (seed
#       3 ends on a smooth A3A4 at 1.04), bf16-mixed 3/5 either way (one thread, AVX-512 EPYC);
#       a seed that stops earlier trains exactly as at 3. At this config's two threads, each
#       demonstration trained on once, the seeds come out otherwise: after 2/5 in float32, 3/5
#       in bf16-mixed (before 5/5 in both)
#   train.demo_repeats 3 — each retraining trains on every demonstrated frame three times: a
#       minimum-jerk demonstration crosses its gap at its peak speed (≈ 13 frames per degree per
#       request there, against the data's 50), and a retraining fitted those frames worst (median
#       angle error 4–9° in 330–360°, against ≤ 4° elsewhere), where the A4→A1 geodesic then
#       decoded a blurred 12–14° frame below the threshold; at the config's two threads after
#       4/5 in float32 and 4/5 in bf16-mixed, against 2/5 and 3/5 (docs/reports/decisions.md)
#   stream.frame_spacing riemannian (the default) — frames at equal length under G, the geodesic
#       at constant speed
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
  warm_start: true
  reference:
    max_observation_edge: 3.0
  rounds: 4
  demo_frames: 600
  demos_per_request: 5
