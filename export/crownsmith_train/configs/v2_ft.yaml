# Model 2.2 (contract crown-completion-v2), phase 2: resume the 2.1 run (configs/v2.yaml) from its
# best checkpoint (step 2000) for the rest of its cosine schedule with the extent loss, which holds
# the crown's mesio-distal and bucco-lingual ends and its occlusal top to the ground truth's
# (Chamfer terms alone leave the crowns too narrow and too low: export/README.md).
extends: v2.yaml
losses:
  extent: 5.0                  # mean |Δ soft end| over ±x, ±y, +z, model units (1 mm = 0.1)
  extent_fraction: 0.01        # 1 % most extreme points per end (82 of 8192 predicted, 41 of 4096 GT)
