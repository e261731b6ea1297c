# The learning-size sample city: 20 h of logs on central Helsinki and 15 generated networks (16 egos each),
# for bench/learn.py. `rotr-data build --recipe sample_city_learn --out DIR`.
recipe_version: 1
name: sample_city_learn
source_type: autoware-mcap
licence: "ODbL-1.0 (© OpenStreetMap contributors) for the Helsinki network; CC0-1.0 (rotr synthetic sample city) for generated networks"
provenance: "rotr built-in sample city, learning size (Eclipse SUMO)"
sample_world:
  seed: 1
  duration_s: 72000
  helsinki: true
  generated_networks: 15
  egos_per_network: 16
  vehicles_per_lane_km_h: 55
  peak_factor: 1.3
  warmup_s: 240
  ego_spread_m: 200
  meter_halted_share: 0.35
  # Domain randomization: each network draws its value from [min, max] (SampleWorldConfig.network_draws),
  # so that a model learns traffic that is not one simulator's constants.
  speed_factor_mean: [0.95, 1.25]     # drivers' mean desired speed / speed limit
  lane_offset_sigma_m: [0.15, 0.45]   # std of a driver's constant offset from the lane centre line, m
  lane_wander_m: [0.05, 0.2]          # amplitude of the slow (15-45 s) lane-keeping wander, m
  perception_noise_scale: [0.5, 2.0]  # factor on every perception noise sigma
  lefthand_share: 0.25                # share of generated networks in left-hand traffic
  parking_edge_share: 0.3             # share of road edges with kerbside parking
ingest:
  allow_partial: false
split:
  val_fraction: 0.1
  stratify_by: [control, source]
