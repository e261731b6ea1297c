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
ingest:
  allow_partial: false
split:
  val_fraction: 0.1
  stratify_by: [control, source]
