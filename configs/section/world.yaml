# @package _global_
# The synthetic driving world written by `e2e-scale generate` (the embedded default data source).
# Generated from the schema's field metadata by `python -m e2e_scale.configs_gen`: edit the fields, not this.
world:
  seed: 0                      # random seed: the same seed gives the same world, byte for byte in tables
  hours: 18.0                  # total driving time to simulate [h]
  regions: 24                  # number of regions (cities), at most the catalogue's 24, in 14 countries
  hub_regions: 3               # regions whose central district is driven heavily: the large session clusters
  hub_share: 0.45              # share of urban driving time spent in the hub districts [fraction]
  session_min_minutes: 3.0     # shortest session [min]
  session_max_minutes: 9.0     # longest session [min]
  state_rate_hz: 10.0          # ego state rate [Hz]
  year: 2024                   # calendar year of the session start times
  road_type_mix:               # target share of driving time per road type, the paper's [fraction]
    motorway: 0.36
    urban: 0.52
    residential: 0.08
    rural: 0.04
  daylight_mix:                # target share of driving time by solar elevation class [fraction]
    day: 0.84                  # sun above the horizon
    night: 0.09                # sun below -6 deg
    twilight: 0.07             # sun between -6 and 0 deg (civil twilight)
  surface_mix:                 # target share of sessions by road surface [fraction]
    dry: 0.7
    wet: 0.25
    snow: 0.05                 # snow or ice
  turn_probability: 0.45       # chance of turning at an intersection that allows a turn [probability]
  lane_changes_per_km: 0.8     # lane-change rate where a same-direction neighbour lane exists [1/km]
  lateral_noise_m: 0.15        # std of the driver's smooth lateral offset from the lane centre [m]
  speed_noise: 0.06            # std of the driver's smooth relative speed variation [fraction]
  ring_scale: 1.0              # size of the motorway and rural ring roads (1: 9-16 km and 6-10 km round) [factor]
  hub_grid_nodes: 7            # nodes per side of a hub region's central street grid [count]
