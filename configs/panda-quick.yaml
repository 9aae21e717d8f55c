# configs/panda.yaml scaled to finish in under 10 minutes on 2 CPU cores: 1000 + 500 training
# steps, at most 2 retrainings.
name: panda-quick
seed: 0
torch_threads: 2
data:
  kind: panda
  demos_per_target: 5
  rate_hz: 1000.0
  # the scene (docs/experiments.md, "Why this scene poses the paper's problem"): every reaching
  # demonstration starts low (0.25 m) and outside its target, below the 0.42 m wall, so every
  # short way between the two clusters runs through it
  targets: {a: [0.50, 0.35, 0.12], b: [0.50, -0.35, 0.12]}
  obstacles: [{name: wall, centre: [0.47, 0.0, 0.21], half: [0.25, 0.02, 0.21]}]
  start_height: 0.25
  start_outward: -0.14  # start 0.21 m from the middle, inside the targets (+0.10, outside: docs/reports/panda.md)
  clearance: 0.12       # the transition passes this high over the wall
  execute_seconds: 2.0  # decoded motions: minimum jerk, at least 2 s,
  velocity_fraction: 0.5  # at most half of Franka's joint velocity limits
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
calibration:
  # the pendulum's τ rule: the 99.9th percentile of MF over the training latents. With
  # the paper's mean + std the after-geodesic of seed 0 (quick) stayed at 2.0 × τ while already
  # collision-free and on the demonstrations, and the loop went on to a retraining whose
  # geodesic cut back through the wall (8.8 × τ)
  threshold: quantile
  threshold_quantile: 0.999
  # narrower RBF kernels, α × 2 of the paper's eq. upal (a deviation): under mf at α × 1 the
  # geodesic of seeds 1 and 4 kept crossing a thin high-MF region over the wall, shorter under
  # G than every demonstration, up to the round limit (after 3/5, a third round did not help);
  # at α × 2 before 5/5, after 5/5 under mf (float32 and bf16-mixed) and under stretch in
  # float32 (bf16-mixed: 5/5, 4/5); α × 3 missed seed 4's round-1 contact at 0.89 τ
  # (docs/reports/decisions.md)
  alpha_scale: 2.0
stream:
  # geoal's stretch, calibrated per curve (docs/experiments.md, "Decision rules"). At α × 2
  # it keeps the before- and after-patterns (one learned transition flagged, bf16-mixed, where
  # the paper's mf is right) and per decision it flags far fewer contact-free pairs inside one
  # reach (every pair across the wall under both); at the paper's α it flagged transitions
  # already learned without contact. It passes grazing contacts of a reach with the wall that
  # mf flags. Per seed and per decision: docs/reports/decisions.md ("The Panda per decision")
  decision: stretch
  rounds: 2
  demo_frames: 4001     # the transition: 4 s at 1 kHz (2 s exceeds Franka's joint velocity limits)
  demos_per_request: 5
  frames: 200           # decoded configurations, re-timed and executed (data.execute_seconds)
