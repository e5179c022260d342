# Default training configuration of the crown-completion model (crown-completion-v1).
# Experiment configs (tiny.yaml, …) are layered over this file: nested keys are merged,
# scalars and lists replace. Units: model frame (0.1 per mm) unless a key says mm.
seed: 0

model:
  name: pointr_lite            # registry key (crownsmith_train.models.REGISTRY)
  params:
    trans_dim: 192
    num_heads: 6
    enc_depth: 4
    dec_depth: 4
    mlp_ratio: 2.0
    knn_k: 8                   # kNN of the geometry-aware first encoder/decoder block
    group_k: 16                # kNN of the DGCNN-lite grouping
    num_queries: 64
    fold_points: 32            # 64 × 32 = 2048 output points
    adaptive_queries: true     # AdaPoinTr-style scored candidates (used when template_prior is false)
    template_prior: true       # residuals on a per-FDI mean crown picked by an in-graph classifier
    num_templates: 28
    residual_scale: 0.15       # max residual 1.5 mm

data:
  gt_points: 2048              # area-weighted samples of crown_gt (model frame) for the Chamfer losses
  dense_gt_points: 20000       # samples (with normals) for the GT DPSR grid (σ = 0)
  antagonist_points: 512       # FPS sample of the cropped antagonist for the interaction loss
  val_fraction: 0.1            # of the training folder, held back for validation curves
  augment: false               # on-the-fly rigid augmentation (thesis: ±0.2 mm, ×0.8–1.2, ±0.35 rad)
  augment_copies: 0            # extra augmented copies per case in the cache (0 = none)
  cache: true                  # tensors cached in DATA/.cache/*.npz

dpsr:
  loss_resolution: 32          # grid of the DPSR loss during training (the manifest says 128 for serving)
  sigma_pred: 2.0              # σ of the predicted grid (SAP units); the GT grid uses σ = 0

train:
  batch_size: 4
  lr: 5.0e-4                   # AdamW, as the thesis authors
  weight_decay: 5.0e-4
  warmup_steps: 100
  max_steps: 1800
  max_minutes: 30.0            # wall-clock budget; training stops at whichever comes first
  min_lr_ratio: 0.05           # cosine decay to lr·ratio at max_steps
  grad_clip: 1.0
  threads: 1                   # torch intra-op threads (1: robust on a shared 2-core machine, where
                               # 2 OpenMP threads stall badly when other processes compete)
  log_every: 20
  ckpt_every: 200
  val_every: 200

losses:                        # weights of the summed training loss (model units; 1 unit = 10 mm)
  infocd: 10.0                 # InfoCD (reduction "mean" ≈ CD-L1 / 2), pred vs GT points
  coarse: 0.5                  # CD-L1 of the query centres vs a GT subsample (no effect with template_prior)
  margin: 10.0                 # margin-line loss (CD-L2, model units², hence the weight)
  normal: 0.5                  # 1 − cos to the nearest GT normal
  dpsr: 5.0                    # tanh-MSE between predicted (σ = 2) and GT (σ = 0) grids
  antagonist: 1.0              # |CD_L1(pred, A) − CD_L1(gt, A)|
  intersection: 0.0            # thesis ch. 7 soft intersection loss (needs psi_context in the batch; off)
  intersection_start_fraction: 0.7   # of max_steps
  margin_k: 300                # predicted points nearest to the GT margin
  classify: 0.2                # cross-entropy of the template classifier (template_prior only)
