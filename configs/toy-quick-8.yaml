# configs/toy-quick.yaml's protocol (200 + 200 training steps, k = 10, three rounds) with all
# seven strategies on eight seeds: 8 × (1 + 7 × 3) = 176 trainings, a paired comparison of the
# strategies that fits a 2-core machine without native bf16 (≈ 13 s a training in float32 on
# an AMD EPYC; configs/toy-20.yaml, the paper's budget on 20 seeds, is ≈ 10 h there).
# Results: docs/reports/toy.md.
name: toy-quick-8
seed: 0
torch_threads: 1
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
  strategies: [mf, max_entropy, random, max_loss, mf_diverse, mf_loss, mf_kcentre]
  seeds: [0, 1, 2, 3, 4, 5, 6, 7]
  k: 10
  rounds: 3
runner:
  kind: dask
  workers: 2
