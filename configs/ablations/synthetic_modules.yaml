# SGNet Table 3 (Baseline, -C, -R, -CR, -CRL) on the real-time semantic network, on CPU:
# FAMNet (width 1/4) with SGNet's modules, trained on the embedded synthetic Virtual KITTI 2
# scenes (the harder variant; synthetic_modules_base.yaml says what it is and why).
#
#   semstereo ablate configs/ablations/synthetic_modules.yaml --seeds 12 --jobs 2
#
# "Baseline" is FAMNet alone (218,341 parameters); C and R read the semantic branch, so every
# other row trains it with its cross-entropy term (+8,882 parameters; C +225, R +505).
#
# BUDGET: 60 minutes on 2 CPU cores, aimed at <= 50 (two 1-thread runs side by side, --jobs 2).
# Measured in the pilot (Baseline and Baseline-CRL, 3 seeds, 150 and 300 steps), process CPU
# time per training step (a 1-thread run on an idle core takes about that in wall time):
# Baseline 0.23 s, Baseline-CRL 0.29-0.33 s (the middle rows are taken as 0.31 s); about 8 s
# per run besides the steps (start-up, the final evaluation of 32 frames, the profile);
# generating the data once: 25 s.
#   per seed: 300 steps x (0.23 + 3 x 0.31 + 0.32) s + 5 x 8 s     = 484 CPU s
#   12 seeds: 12 x 484 s                                            = 5,808 CPU s
#   on 2 cores: 5,808 / 2 = 2,904 s = 48 min (the pilot's six 300-step runs, seeds 0-2 of
#   Baseline and Baseline-CRL, are reused: 44 min of new work) + the data: <= 50 min.
# RESULT (docs/ablations.md): 60 runs, about 5,100 CPU s (43 min of two cores); the CRL -
# Baseline EPE interval came out 0.185 px wide, 3.7x the goal (the 12 seeds' spread, 0.146 px,
# was larger than the pilot's). The plan, from the pilot:
# THE CI GOAL IS NOT MET, by about 2.7x. The pilot's per-seed CRL - Baseline EPE differences
# had a standard deviation of 0.137 px at 150 steps and 0.106 px at 300 (3 seeds each). With
# sd = 0.106 the seed-level t-test's 95 % interval is 2 t(S-1) sd / sqrt(S) wide: 0.135 px at
# 12 seeds; under 0.05 px needs about 72 seeds (2 x 1.99 x 0.106 / sqrt(72) = 0.050), i.e.
# 72 x 484 CPU s = 9.7 CPU hours, 4.8 hours on 2 cores (Baseline and Baseline-CRL alone: 72
# seeds x 181 CPU s = 1.8 hours). Neither fits 60 minutes, and more steps per run do not buy it
# back: the spread fell by about a quarter from 150 to 300 steps while the cost doubled, which
# at a fixed budget (half the seeds) leaves the interval about as wide (both spreads are 3-seed
# estimates, themselves uncertain by about +-50 %; the 12-seed run measures it). The trade-off
# chosen: all five rows, 12 seeds, the calibrated seed-level t-test (statistics.method: seed_t),
# and the interval reported as it is; the hierarchical bootstrap would give a narrower interval
# only by being anti-conservative with few seeds (docs/ablations.md).
title: "SGNet Table 3 on FAMNet + SGNet modules, harder synthetic Virtual KITTI 2 (CPU)"
base: synthetic_modules_base.yaml
reference: Baseline
variants:
  - name: Baseline
    label: Baseline (FAMNet)
    overrides:
      model.semantic.enabled: false
      model.confidence.enabled: false
      model.residual.enabled: false
      loss.boundary.enabled: false
      loss.smooth.enabled: false
  - name: Baseline-C
    overrides:
      model.residual.enabled: false
      loss.boundary.enabled: false
      loss.smooth.enabled: false
  - name: Baseline-R
    overrides:
      model.confidence.enabled: false
      loss.boundary.enabled: false
      loss.smooth.enabled: false
  - name: Baseline-CR
    overrides:
      loss.boundary.enabled: false
      loss.smooth.enabled: false
  - name: Baseline-CRL  # the base config: every SGNet module
table:
  columns:
    - {name: Semantic branch, key: model.semantic.enabled}
    - {name: Confidence module, key: model.confidence.enabled}
    - {name: Residual module, key: model.residual.enabled}
    - {name: Loss module, key: [loss.boundary.enabled, loss.smooth.enabled]}
profile: {runs: 3, warmup: 1}
statistics: {method: seed_t}
