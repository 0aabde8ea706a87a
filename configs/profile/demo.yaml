# @package _global_
# The laptop study: the whole pipeline on 2 CPU cores within pipeline.budget_s (`make demo`; times: docs/benchmarks.md).
# A 10 h world, a frame every 5 s at 128x48 (trained at 64x24), a ladder of 7 rungs from 1/8 h to 8 h.
run_name: demo                 # artifact folder prefix
world:
  hours: 10.0                  # total driving time [h]: the 8 h top rung within the 8.5 h train share, 15 % held out
split:
  ratios:                      # share of hours per split [fraction]: a 1 h test split measures each rung; more test sessions narrow its interval, denser frames than ~2 s do not (scripts/held_out_widths.py)
    train: 0.85
    val: 0.05
    test: 0.10
held_out_frames:
  stride:                      # held-out sessions rendered densely after the split (training keeps a frame every 5 s) [states]
    val: 20                    # a val frame every 2 s: ~900 samples (fit-laws fits test; val is shown beside it) [states]
    test: 10                   # a test frame every 1 s: ~3,500 samples of 8 sessions, what fit-laws fits [states]
ladder:
  min_hours: 0.125             # smallest training split [h]: 7.5 min, ~90 frames; half of it is too few frames to beat constant velocity (docs/study.md)
  max_hours: 8.0               # largest training split [h]: 7 rungs, within the ~8.5 h train share
  segment_minutes: 1.0         # segment length [min]: sessions are 3-9 min here
model:
  prior: constant_velocity     # the head predicts offsets from straight-ahead-at-current-speed, so 45 frames do not have to teach kinematics [-]
train:
  image_width: 64              # training image width [px]: a quarter of the rendered pixels, so more samples/s
  image_height: 24             # training image height [px]
  precision: auto              # fp32 or bf16 by a few-second probe of this machine: which is faster depends on the CPU [-]
  memory_format: auto          # the encoder's layout (contiguous or channels-last) by the same probe: which is faster depends on the CPU [-]
  batch_size: 16               # effective batch [samples]: small, so a small rung still gets many optimiser steps
  base_lr: 0.001               # learning rate at base_batch, scaled linearly with the batch (the paper's rule)
  base_batch: 64               # batch base_lr refers to [samples]: lr 2.5e-4 at batch 16
  base_epochs: 2.0             # m of the schedule m*(1+l-k): the 8 h rung sees its data twice; one pass leaves the ladder under-trained [epochs]
  min_steps: 200               # every rung gets at least this many steps [steps]: below it the curve measures optimisation, not data
  min_epochs: 6.0              # epoch floor after the schedule: the 8 h and 4 h rungs move (2 -> 6, 4 -> 6 epochs), so the top rungs leave the straight-path plateau (docs/study.md) [epochs]
  checkpoint_every: 500        # checkpoint interval [steps]: at most what a resumed run repeats; each checkpoint writes the model and Adam (0.2 GB)
fit_laws:
  short_ladder: shrink         # 7 rungs, fewer than the selection's 6 + 2: fit the first 5, score the last 2 [fallback|shrink]
  bootstrap:
    replicates: 300            # bootstrap replicates per fit [count]: enough for 95 % intervals, in less time than the default 1000
pipeline:
  plan_data: true              # the data-collection plan after the laws: it refits Table 2's bootstrap once, no training [bool]
  plan_check: true             # test the plan's assumption: the 4h-turning rung trained and evaluated with the study's seeds, only where budget_s holds it after the study [bool]
  budget_s: 900                # size the study to 15 min from a few-second probe of this machine: nothing shrinks where it fits; a slower one drives fewer closed-loop km, then trains fewer steps (decision in the report) [s]
  budget_seeds: 2              # two seeds a rung where both fit the budget, so the report can tell a rung's data from its draw; one where they do not (said in the report) [count]
plan_data:
  on_unreachable: note         # a default target below a short ladder's law floor is listed in the plan, not fatal to the study [note|fail]
closed_loop:
  length_km: 1.0               # distance each instance drives [km]: shorter drives save little (the diagnosis does not shrink with them) and widen MDBF's intervals
  instances: 2                 # drives per scenario [count]
report:
  protocol_why:                # config key -> why the demo departs from the paper there (the Protocol table) [text]
    ladder.min_hours: "a 1/16 h rung holds ~40 frames, too few to train a model that beats constant velocity; the ladder starts at the smallest rung that does (docs/study.md)"
    fit_laws.selection_fit_rungs: "a ladder of 7 rungs: the selection fits the first 5 and scores the last 2, the paper's 2 scored rungs (fit_laws.short_ladder)"
    train.min_steps: "the 3 smallest rungs would train 48-168 steps: the curve would measure optimisation, not data"
    train.min_epochs: "at the paper's 2 epochs the 8 h rung stays under-trained on a straight-path plateau and drives worse than smaller rungs; 6 epochs for the upper rungs train it out (docs/study.md)"
