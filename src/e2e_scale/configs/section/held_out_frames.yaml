# @package _global_
# `e2e-scale held-out-frames`: the synthetic world's val/test sessions rendered densely for evaluate.
held_out_frames:
  stride: 10                   # a frame every n-th 10 Hz state of a held-out session (training keeps camera.stride); null: evaluate on the log's own frames [states]
  splits: [val, test]          # held-out splits rendered densely
  workers: 2                   # rendering processes [processes]
