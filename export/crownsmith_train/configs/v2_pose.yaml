# Model 2.3 (contract crown-completion-v2), phase 3: resume the 2.2 run at step 2500 on the data
# whose teeth take the SSM's full pose variation (generate-data --pose-scale 1.0) for 1,000 more
# steps. The cosine schedule is stretched to 4,000 steps so that the new data is learnt at a
# learning rate of ≈ 0.36 × the peak rather than at the 2.2 run's floor.
extends: v2_ft.yaml
train:
  max_steps: 4000
  max_minutes: 170.0           # summed over all phases (2.1: 47 min to step 2000, 2.2: +15 to 2500)
