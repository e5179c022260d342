# Phase 2 of models/default: resume the default run (phase 1: default.yaml) with a longer cosine
# schedule, a penetration hinge against the antagonist and the template classifier's own choice
# in half of the batches (so the residual head learns to repair a wrong template too).
train:
  max_steps: 3200
  teacher_forcing: 0.5          # probability of giving the GT template slot (1.0 = always)
losses:
  penetration: 50.0             # relu(clearance − signed distance to the antagonist), model units
  penetration_clearance: 0.005  # 0.05 mm
