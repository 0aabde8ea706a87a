# @package _global_
# `e2e-scale evaluate`: open-loop ADE, FDE and MR of a trained run (paper §5).
# Generated from the schema's field metadata by `python -m e2e_scale.configs_gen`: edit the fields, not this.
evaluate:
  splits: [val, test]          # splits of make-splits to evaluate on
  batch_size: 128              # inference batch [samples]
  miss_threshold_m: 2.0        # MR counts endpoints further than this from the truth [m]
  figure_samples: 8            # frames drawn in the predicted-vs-true figure [count]
  interval:                    # bootstrap interval of every ADE/FDE/MR (and its replicates, which fit-laws resamples)
    level: 0.95                # confidence level of the percentile interval [fraction]
    replicates: 1000           # bootstrap replicates; fit-laws draws from them [count]
    block_s: 30.0              # resampling unit: contiguous stretches of one session this long (nearby frames are correlated); 0: single frames [s]
    seed: 0                    # random seed of the draws; the same for every rung, so rungs stay paired [int]
