# @package _global_
generate:
  workers: 2                   # worker processes for map building, driving and rendering [processes]
  contact_sheet_frames: 12     # sample front frames on the contact sheet (paper Figure 2) [frames]
  contact_sheet_width: 367     # width of each contact-sheet frame [px]
