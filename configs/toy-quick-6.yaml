# configs/toy-quick.yaml's protocol (200 + 200 training steps, k = 10, three rounds) with six
# strategies (mf_diverse left out: worse than mf at p = 0.009 in docs/reports/toy.md) on six
# seeds: 6 × (1 + 6 × 3) = 114 trainings, a paired comparison of the new strategies that fits a
# 2-core machine without native bf16 (≈ 22 s a training on one float32 thread of an AMD EPYC,
# two Dask workers; configs/toy-20.yaml, the paper's budget on 20 seeds, is ≈ 8 h there).
# Results: docs/reports/toy.md.
name: toy-quick-6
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
  strategies: [mf, max_entropy, random, max_loss, mf_loss, mf_kcentre]
  seeds: [0, 1, 2, 3, 4, 5]
  k: 10
  rounds: 3
runner:
  kind: dask
  workers: 2
