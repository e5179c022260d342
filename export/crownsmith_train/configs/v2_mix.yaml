# Model 2.4 (contract crown-completion-v2), phase 3: resume the 2.2 run at step 2500 on data whose
# upper jaws are drawn from two real sources, teeth-ssm dentition 0 and the labelled upper-arch
# intraoral scan real-arch-example (generate-data --sources 0,2; each tooth's pose at 0.35 × the
# SSM's covariance, as phases 1–2), for 1,000 more steps on 2.3's phase-3 schedule (cosine
# stretched to 4,000 steps). Only the data differs from 2.3's phase 3.
extends: v2_pose.yaml
