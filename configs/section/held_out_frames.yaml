# @package _global_
# `e2e-scale held-out-frames`: the synthetic world's val/test sessions rendered densely for evaluate.
# Generated from the schema's field metadata by `python -m e2e_scale.configs_gen`: edit the fields, not this.
held_out_frames:
  stride:                      # a frame every n-th 10 Hz state of each held-out split's sessions (training keeps camera.stride); null: evaluate that split on the log's own frames [states]
    val: 10                    # every 1 s [states]
    test: 10                   # every 1 s [states]
  workers: 2                   # rendering processes [processes]
