# The main job's model: a small SGNet (all three semantic modules on: semantic branch,
# confidence, category-wise residual) on a width-0.25 PSMNet with GwcNet's combined volume,
# trained on 2 CPU cores in about 9 minutes on the embedded synthetic Virtual KITTI 2 data.
#   semstereo demo                      # synthesise, train, evaluate, compare with SGBM
#   semstereo train configs/demo.yaml   # the training part alone
# The data is generated under data/synthetic_vkitti2 on first use; point `root` at real
# Virtual KITTI 2 (and turn `synthesize` off) to train the same model on the real thing.
#
# What was tried for this budget (about 9 minutes of training on an idle 2-core machine; the
# held-out frames of the demo; SGBM: EPE 0.667 px, D1 4.08 %, poles 1.17 px, signs 0.69 px).
# Steps chosen so that each candidate's projected idle time is about 9 minutes (s/step: one
# 2-thread process on the idle machine); the FAMNet runs were trained one thread each beside
# other jobs, at the same step counts:
#   this model, PSMNet + SGNet width 0.25, 600 steps, 0.94 s/step  EPE 0.788  D1 4.02  poles 6.06  signs 3.39
#     (2026-12-16, README "Demo results"; 0.745 / 3.61 on 2026-12-13 with Tree in the boundary mask)
#   FAMNet + SGNet width 1.0, 650 steps, 0.81 s/step                EPE 0.873  D1 4.33  poles 5.95  signs 3.53
#   FAMNet + SGNet width 0.5, 870 steps, 0.62 s/step                EPE 1.274  D1 9.54  poles 6.21  signs 4.29
#   FAMNet + SGNet width 1.0 + refinement (16 ch), 600 steps        EPE 0.946  D1 4.65  poles 6.17  signs 3.77
#   FAMNet + SGNet width 0.75 + refinement (16 ch), 720 steps       EPE 0.789  D1 4.06  poles 6.08  signs 3.86
# (FAMNet: top-2 at 1/4, convex upsampling, random MobileNetV2 weights; refinement:
# model.famnet.refinement, StereoNet's image-guided full-resolution refinement.) On this
# budget the real-time network learns more slowly per second than this one, and no candidate
# recovers poles or signs: matching at 1/4 resolution loses them, and the image-guided
# refinement did not bring them back in 600-720 steps.
name: demo
seed: 0
data:
  label_set: vkitti2
  train:
    - {name: vkitti2, root: data/synthetic_vkitti2, split: train,
       variations: [clone, 15-deg-left], synthesize: true}
  val:
    - {name: vkitti2, root: data/synthetic_vkitti2, split: val,
       variations: [clone, 15-deg-left], synthesize: true}
  augment:
    # whole 128x384 frames: on this budget they beat 96x256 crops (EPE 0.76 vs 0.80 px for
    # the same training time), because near poles and signs at the image edges stay in view
    crop_size: [128, 384]
    # the synthetic train and val scenes come from one renderer: colour jitter only slows
    # learning here (0.745 vs 0.759 px); switch it on for real data
    photometric: false
  # data loading in the training process: with 2 cores, a worker process beside 2 OpenMP
  # threads stalls both (1.1 s/step instead of 0.63 s/step at 96x256)
  num_workers: 0
model:
  backbone: psmnet
  max_disp: 48   # the held-out frames' disparities stay below 40 px
  width: 0.25
  spp_pool_sizes: [16, 8, 4, 2]
  # group-wise correlation + concatenation (GwcNet's volume) on the PSMNet branch: on this
  # budget it learns much faster than concatenation alone (EPE 1.19 vs 1.69 px after 250 steps)
  cost_volume: {type: gwc_concat}
  semantic: {enabled: true, channels: 64, pool_sizes: [1, 2, 3, 6]}
  confidence: {enabled: true, mode: mul, channels: 8}
  residual: {enabled: true}
loss:
  disp_weights: [0.5, 0.7, 1.0]   # SGNet: disp1, disp2, disp4
  sem_weight: 1.0
  boundary: {enabled: true, weight: 0.5}
  smooth: {enabled: true, weight: 0.5, threshold: 3.0}
train:
  # a fixed step count (reproducible figures on any machine); the wall-clock cap stops a much
  # slower machine early (with a checkpoint, and the demo still evaluates)
  max_steps: 600
  max_minutes: 15
  batch_size: 2
  optimizer: {name: adam, lr: 0.002, betas: [0.9, 0.999]}
  # 2e-3, then 2e-4 for the last 20 % (a pure function of the step; `semstereo demo --steps N`
  # scales the milestone with N)
  schedule: {name: multistep, unit: step, milestones: [480], gamma: 0.1, warmup_steps: 20}
  ckpt_every: 100
  eval_every: 1000000   # only the final evaluation
  log_every: 20
  image_every: 200
  keep_last: 2
  device: auto
