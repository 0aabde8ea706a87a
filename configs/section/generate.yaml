# @package _global_
# Generated from the schema's field metadata by `python -m e2e_scale.configs_gen`: edit the fields, not this.
generate:
  workers: 2                   # worker processes for map building, driving and rendering [processes]
  contact_sheet_frames: 12     # sample front frames on the contact sheet (paper Figure 2) [frames]
  contact_sheet_width: 367     # width of each contact-sheet frame [px]
  recovery: false              # add recovery clips: drives that start off the lane centre and steer back
  recovery_share: 0.1          # recovery clips' share of the world's frame states [fraction]
  recovery_clip_s: 8.0         # length of a recovery clip [s]
  recovery_offset_m: 1.0       # largest lateral offset at a clip's start (drawn in 30-100 %, either side) [m]
  recovery_heading_deg: 4.0    # largest heading error at a clip's start (either side) [deg]
  recovery_settle_s: 3.0       # time a clip takes back to the lane centre [s]
  recovery_stride: 5           # a frame every n-th state in recovery clips [states]
