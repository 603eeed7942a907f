# The base of configs/ablations/synthetic_modules.yaml (SGNet Table 3 on CPU): the real-time
# network with every SGNet module (as configs/famnet/famnet_sgnet.yaml: the semantic branch on
# the U-Net's 1/4 map, the confidence weighting FACV's volume, the category-wise residual, the
# boundary and smooth losses) at CPU scale: width 1/4 (218 K parameters without the modules,
# 228 K with them), max disparity 48, 64x192 crops of 64x192 frames (whole frames), batch 4,
# 300 steps of Adam at 2e-3, 2e-4 from step 240, one thread (two runs side by side on 2 cores).
#
# Data: 16 synthetic street scenes x 8 frames (clone), generated at data/synthetic_modules on
# first use (about 25 s, 6.5 MB), in the harder variant (docs/synthetic.md): half the texture
# contrast of every surface, sky reflections on vehicles, a per-view exposure and brightness
# ramp of up to 20 %, sensor noise of 4 grey levels, ribbed cladding on half the facades. The
# same data and schedule for every variant; 12 scenes train (96 frames), 4 other scenes
# validate (32 frames: Scene02, Scene06, Scene18, Scene20).
name: synthetic_sgnet_rt
data:
  label_set: vkitti2
  train:
    - {name: vkitti2, root: data/synthetic_modules, split: all, variations: [clone], synthesize: true,
       scenes: [Scene01, Scene21, Scene22, Scene23, Scene24, Scene25, Scene26, Scene27, Scene28,
                Scene29, Scene30, Scene31]}
  val:
    - {name: vkitti2, root: data/synthetic_modules, split: all, variations: [clone], synthesize: true,
       scenes: [Scene02, Scene06, Scene18, Scene20]}
  augment:
    crop_size: [64, 192]
    photometric: false
  num_workers: 0
  synthetic:
    scenes: 16
    frames_per_scene: 8
    size: [64, 192]
    seed: 0
    variations: [clone]
    hard: {low_texture: 0.5, reflective: 0.5, illumination: 0.2, noise: 4.0, repeated: 0.5}
model:
  network: famnet
  max_disp: 48
  width: 0.25
  encoder: {pretrained: ""}
  famnet: {semantic_channels: 48}
  semantic: {enabled: true, pool_sizes: [1, 2, 3, 6], num_classes: 0}
  confidence: {enabled: true, mode: mul, channels: 8, target: volume}
  residual: {enabled: true}
loss:
  disp_weights: [0.3, 1.0]
  sem_weight: 1.0
  boundary: {enabled: true, weight: 0.5}
  smooth: {enabled: true, weight: 0.5, threshold: 3.0}
train:
  max_steps: 300
  batch_size: 4
  optimizer: {name: adam, lr: 2.0e-3}
  schedule: {name: multistep, unit: step, milestones: [240], gamma: 0.1}
  ckpt_every: 1000000
  eval_every: 1000000
  log_every: 50
  image_every: 0
  keep_last: 1
  device: cpu
  num_threads: 1
