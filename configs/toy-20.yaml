# configs/toy.yaml with 20 seeds instead of 5: enough paired lanes for the paired
# test of MF's AUC advantage over random and max-entropy. 20 × (1 + 7 × 7) = 1 000 trainings from
# scratch, 4 × configs/toy.yaml's. Two Dask workers of one torch thread each: on a 2-core AMD EPYC
# in float32 that trains faster than one process of two threads, ≈ 8 h for the run instead of
# ≈ 10 h (measured: docs/reports/toy.md, "The 20-seed run").
name: toy-20
seed: 0
torch_threads: 1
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
  seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19]
  k: 10
  rounds: 7
runner:
  kind: dask
  workers: 2
