# The main job's model: real-time semantic stereo, FAMNet with every SGNet module on, trained
# on 2 CPU cores on the embedded synthetic Virtual KITTI 2 data.
#   semstereo demo                      # synthesise, train, evaluate, compare with SGBM
#   semstereo train configs/demo.yaml   # the training part alone
# The data is generated under data/synthetic_vkitti2 on first use; point `root` at real
# Virtual KITTI 2 (and turn `synthesize` off) to train the same model on the real thing.
# (provisional: the measured comparison of the candidates follows)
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
    # whole 128x384 frames: near poles and signs at the image edges stay in view (on the
    # previous, PSMNet-based demo model they beat 96x256 crops: EPE 0.76 vs 0.80 px)
    crop_size: [128, 384]
    # the synthetic train and val scenes come from one renderer: colour jitter only slows
    # learning here (previous demo model: 0.745 vs 0.759 px); switch it on for real data
    photometric: false
  # data loading in the training process: with 2 cores, a worker process beside 2 OpenMP
  # threads stalls both (1.1 s/step instead of 0.63 s/step at 96x256)
  num_workers: 0
model:
  network: famnet
  max_disp: 48
  width: 1.0
  encoder: {pretrained: ""}
  famnet:
    topk: 2
    semantic_channels: 48
  semantic: {enabled: true, pool_sizes: [1, 2, 3, 6]}
  confidence: {enabled: true, mode: mul, channels: 8, target: volume}
  residual: {enabled: true}
loss:
  disp_weights: [0.3, 1.0]
  sem_weight: 1.0
  boundary: {enabled: true, weight: 0.5}
  smooth: {enabled: true, weight: 0.5, threshold: 3.0}
train:
  max_steps: 900
  max_minutes: 15
  batch_size: 2
  num_threads: 2
  optimizer: {name: adam, lr: 0.002, betas: [0.9, 0.999]}
  schedule: {name: multistep, unit: step, milestones: [720], gamma: 0.1, warmup_steps: 20}
  ckpt_every: 300
  eval_every: 1000000   # only the final evaluation
  log_every: 20
  image_every: 300
  keep_last: 2
  device: auto
