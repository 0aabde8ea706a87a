# @package _global_
# `e2e-scale train`: Adam, cosine to 0, linearly decreasing epochs (paper §5.1, appendix "Hyperparameters").
# Generated from the schema's field metadata by `python -m e2e_scale.configs_gen`: edit the fields, not this.
train:
  seed: 0                      # seed of the weights' init, the batch order and augmentation
  base_epochs: 2.0             # m of the schedule: a 2^k h rung trains m*(1+l-k) epochs, l = log2(ladder.max_hours)
  batch_size: 64               # effective batch over all processes [samples]
  micro_batch: null            # forward/backward chunk per process (gradient accumulation); null: whole share [samples]
  base_lr: 0.001               # learning rate at base_batch; lr = base_lr * batch_size / base_batch
  base_batch: 1024             # batch size base_lr refers to [samples]
  precision: fp32              # fp32 (the paper's) | bf16 (autocast) | auto (the faster of the two on this machine, probed once and cached under <paths.root>/.probes; CUDA: bf16 if supported) [-]
  memory_format: contiguous    # contiguous | channels_last | auto (the faster on this machine, from the precision probe): the encoder's layout, a speed choice outside the key [-]
  image_width: null            # training image width; null: the frames' own [px]
  image_height: null           # training image height; null: the frames' own [px]
  frame_cache: auto            # auto | true | false: decode frames once into a resized uint8 cache artifact; auto: where it fits the budget
  frame_cache_budget_gb: auto  # the cache's budget; auto: min(half the free disk at paths.root, half the RAM), so the page cache holds it [GB]
  decode: auto                 # auto | cpu | gpu: where JPEGs are decoded without the cache; cpu: cv2 in the workers, gpu: batched on the device (auto: gpu on CUDA)
  cache_workers: 2             # threads decoding JPEGs into the cache [threads]
  checkpoint_every: 200        # checkpoint interval (and at the end) [steps]
  log_every: 1                 # step-log interval [steps]
  workers: 0                   # DataLoader worker processes; 0 with the cache on 2 cores [processes]
  prefetch: 2                  # batches each worker loads ahead [batches]
  threads: null                # torch threads per process; null: cores / processes - workers [threads]
  device: auto                 # auto (cuda if present) | cpu | cuda
  max_steps: null              # cap on the schedule's total steps; null: the full schedule [steps]
  min_steps: 0                 # floor on a rung's optimiser steps (more epochs for small rungs); 0: the paper's schedule [steps]
  warmup_steps: 0              # linear learning-rate ramp from ~0 over the first steps, under the cosine (the paper: none) [steps]
  min_epochs: 0.0              # floor on a rung's epochs, after the schedule (the paper: none): the top rung's 2 epochs can stop a small-step run short [epochs]
  fault_at_step: null          # testing only: SIGKILL the process when this step begins [step]
  step_delay_s: 0.0            # testing only: sleep before each step, to catch a run mid-way (sweep tests) [s]
  progress: true               # tqdm progress bar
  augment:
    enabled: false             # colour jitter and blur on training images
    brightness: 0.2            # brightness factor range 1 +- this [fraction]
    contrast: 0.2              # contrast factor range 1 +- this [fraction]
    saturation: 0.2            # saturation factor range 1 +- this [fraction]
    blur_probability: 0.2      # share of images blurred [fraction]
    blur_sigma: 1.0            # Gaussian blur sigma [px]
