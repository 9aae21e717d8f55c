# configs/toy.yaml with 20 seeds instead of 5: enough paired lanes for the paired
# test of MF's AUC advantage over random and max-entropy. 20 × (1 + 5 × 7) = 720 trainings from
# scratch, about 4 × configs/toy.yaml's time.
name: toy-20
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
  strategies: [mf, max_entropy, random, max_loss, mf_diverse]
  seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19]
  k: 10
  rounds: 7
