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
