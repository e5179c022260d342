# CI smoke run: a small model for a couple of minutes on procedural data.
seed: 0
model:
  params:
    trans_dim: 64
    num_heads: 4
    enc_depth: 1
    dec_depth: 1
    num_queries: 32
    fold_points: 64
data:
  dense_gt_points: 4000
train:
  batch_size: 2
  max_steps: 30
  max_minutes: 1.5
  warmup_steps: 5
  log_every: 5
  ckpt_every: 10
  val_every: 10
dpsr:
  loss_resolution: 16
