# The illustrative experiment (paper Section toy_experiment, appendix table "toy"): pool-based
# active learning, seven strategies, five seeds, k = 10 points per round, 7 rounds: 5 × (1 + 7 × 7)
# = 250 trainings. `geoal run configs/toy.yaml` — ≈ 40 min on 2 cores with native bf16 (8.6 s a
# training), ≈ 2.6 h in float32 on a 2-core AMD EPYC (37 s a training; docs/reports/toy.md).
name: toy
seed: 0
torch_threads: 2
data:
  kind: toy
  n_train: 3300
  n_test: 2000
  n_pool: 2000
model:
  z_dim: 2
  encoder_hidden: 512
  encoder_layers: 2
  decoder: mlp
  decoder_hidden: 512
  decoder_layers: 2
  mean_activation: softplus
train:
  lr: 2.0e-3
  batch_size: 150
  n_importance: 5
  warmup_steps: 600
  rbf_steps: 600
acquisition:
  # mf_loss: mf's and max_loss's rankings interleaved (each fills the region the other
  # leaves: the transition, the missing arc); mf_kcentre: a batch spread by k-centre
  # over the top 3k MF points. Measured at 20 seeds (configs/toy-20.yaml, docs/reports/toy.md):
  # mf_loss's AUC 1.00× mf's (p = 0.92) and 1.06× max_loss's; mf_kcentre 1.05× mf's (worse,
  # p = 0.021)
  strategies: [mf, max_entropy, random, max_loss, mf_diverse, mf_loss, mf_kcentre]
  seeds: [0, 1, 2, 3, 4]
  k: 10
  rounds: 7
