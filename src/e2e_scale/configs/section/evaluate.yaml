# @package _global_
# `e2e-scale evaluate`: open-loop ADE, FDE and MR of a trained run (paper §5).
evaluate:
  splits: [val, test]          # splits of make-splits to evaluate on
  batch_size: 128              # inference batch [samples]
  miss_threshold_m: 2.0        # MR counts endpoints further than this from the truth [m]
  figure_samples: 8            # frames drawn in the predicted-vs-true figure [count]
