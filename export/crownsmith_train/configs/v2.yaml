# Model 2.0 (contract crown-completion-v2), layered over default.yaml.
# - The request's FDI is a graph input (`fdi`, 0 = unknown → the in-graph classifier decides).
# - A refinement stage turns the 2,048-point template/residual cloud into 8,192 oriented points.
# - Training: InfoCD on the fine and (down-weighted) base clouds, normal loss + local normal
#   consistency and tangent-plane (anti-lump) terms, DPSR indicator MSE, antagonist interaction,
#   penetration hinge, and the thesis ch. 7 intersection loss switched on for the last 30 %.
# Schedule (2 CPU cores, measured s/step in export/README.md): see export/scripts/train_default.sh.
model:
  params:
    fdi_input: true
    up_factor: 4               # 64 × 32 × 4 = 8192 output points
    up_dim: 64
    up_knn: 8
    up_scale: 0.03             # learned child offsets ≤ 0.3 mm
    up_normal_scale: 0.5

data:
  gt_points: 4096              # GT samples for the fine-cloud Chamfer terms
  augment_copies: 0
  prepare_workers: 2           # case caches (GT + intersection grids) computed in 2 processes

train:
  batch_size: 4
  max_steps: 3000
  max_minutes: 125.0           # training share of the 2.5 h budget on 2 CPU cores (wall clock, summed over resumes)
  warmup_steps: 100
  teacher_forcing: 0.8         # share of steps that get the GT FDI (as a request would); the rest
                               # run the classifier (FDI 0), so both graph paths are trained
  ckpt_every: 100              # resumable: checkpoint.pt every 100 steps (≈ 5 min)
  val_every: 250

losses:
  infocd: 10.0                 # fine cloud (8192) vs GT
  base_infocd: 3.0             # base cloud (2048) vs GT: keeps the residual head honest
  margin: 10.0
  normal: 1.0
  normal_consistency: 0.5      # 1 − n_i·n_j over the 8 nearest predicted neighbours
  tangent_plane: 2.0           # ((p_j − p_i)·n_i)² / |p_j − p_i|² over the same neighbours (lumps)
  smooth_anchors: 1024         # anchors of the two terms above (a strided subset of the output)
  dpsr: 5.0
  antagonist: 1.0
  penetration: 20.0
  penetration_clearance: 0.005
  intersection: 1.0            # thesis ch. 7: on late …
  intersection_start_fraction: 0.7   # … from 70 % of max_steps
  classify: 0.2
