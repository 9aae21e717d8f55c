# The toy comparison scaled down for `make demo` (under 5 minutes on 2 CPU cores): the paper's
# architecture and k = 10, three strategies (the paper's), two seeds, three rounds, fewer steps.
name: toy-quick
seed: 0
torch_threads: 2
data:
  kind: toy
model:
  decoder: mlp
  decoder_hidden: 512
  decoder_layers: 2
  mean_activation: softplus
train:
  lr: 2.0e-3
  batch_size: 150
  n_importance: 5
  warmup_steps: 200
  rbf_steps: 200
acquisition:
  strategies: [mf, max_entropy, random]
  seeds: [0, 1]
  k: 10
  rounds: 3
