# @package _global_
# The paper's study: what its 16-8192 h ladder needs at 10 Hz and 734x270. For a cluster, never run in CI.
run_name: paper                # artifact folder prefix
world:
  hours: 8600.0                # 8192 h of training data at 96 %, plus val and test [h]
  hub_share: 0.3               # share of urban time in hub districts [fraction]
  session_min_minutes: 10.0    # shortest session [min]
  session_max_minutes: 40.0    # longest session [min]
camera:
  width: 734                   # image width [px], the paper's
  height: 270                  # image height [px], the paper's
  stride: 1                    # every 10 Hz state is a frame [states]
generate:
  workers: 64                  # worker processes [processes]
label:
  min_turn_deg: -1.0           # below 0: every fork is a turn, and only forks (the paper's §3.3 rule) [deg]
ladder:
  min_hours: 16.0              # smallest training split [h], the paper's
  max_hours: 8192.0            # largest training split [h], the paper's
train:
  batch_size: 1024             # effective batch over all processes [samples]: the paper's, where base_lr 0.001 applies (appendix E); train.micro_batch sets what one GPU holds
fit_laws:
  backbones: [rn18, rn50]      # both backbones of the paper [names]
  camera_sets: [front, three]  # 1 and 3 cameras [names]
  max_hours_by_cameras:        # the paper trained 3 cameras up to 1024 h only [h]
    three: 1024.0
  backbones_by_cameras:        # ... and with the ResNet-18 only (§6.2.3): 10 + 10 + 7 = 27 runs per seed [names]
    three: [rn18]
report:
  protocol_why:                # config key (or the setting, for a choice in code) -> why this profile departs from the paper there [text]
    source: "the paper's data is internal; the synthetic world stands in (source= runs real logs)"
    train.batch_size: "the paper prints the learning rate at batch 1024 and its linear rule, not the batch it trained with; 1024 is the batch the rate is given at"
    fusion of image, action and kinematic features: "the paper's equation shows the cross-attention alone; ours is the transformer's residual block around it (LayerNorm of the sum), kept in every profile so all curves share one network"
    label.alpha: "App. A takes the best-scoring DMAP path without printing α or a floor; ours scores the lane corridor (real drivers turn metres off the centre line) and abstains below a score or margin instead of guessing"
    training loss: "the paper names no loss; L1 on the waypoints in metres is what FDE and ADE measure"
    initialisation: "the paper names no pretrained weights; random initialisation keeps the data the only source of what the model knows"
    model.planner_width: "§6.3 names planner head dimensions of 256, 512 and 1024, not the layout that makes 7.2 M; at width 1024 (token 512, 2 layers) ours counts 4.5 % fewer"
    fit_laws.objective: "the paper fits 'following' Alabdulmohsin et al. without printing objective or bounds; fit_laws.objective=reference is their code's objective"
    fit_laws.tie_tolerance: "the paper prefers M2 over M4 by Occam's razor when both achieve the lowest MSE, without a margin; 1 % makes 'tie' a number"
    closed_loop.sim: "DRIVE Sim is not public; the synthetic world's renderer drives the same model on the same world it was trained on"
    closed_loop.scenarios: "the world has no dedicated highway scenario set; motorway and rural rings are its lane-keeping roads with the least traffic"
