# Model 2.4 (contract crown-completion-v2), phase 4: the phase-3 run (configs/v2_mix.yaml, step
# 3500) continued on the same data (crowns without their cervical caps, upper jaws from dentition 0
# and real-arch-example) for 1,500 more steps on a cosine schedule stretched to 6,000 steps: a
# warm restart at ≈ 0.37 × the peak learning rate, ending at ≈ 0.07 ×. The 2,500 steps of phases
# 1–2 learnt crowns that overhang a narrow margin (the caps' shelf); phase 3's 1,000 steps at the
# end of its schedule left the crowns 1–2 mm too wide on the real held-out set v2.
extends: v2_mix.yaml
train:
  max_steps: 6000
  max_minutes: 250.0           # summed over all phases
losses:
  intersection_start_fraction: 0.4   # on since step 2800 of phase 3: stays on (0.4 × 6000 = 2400)
