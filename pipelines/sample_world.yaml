# Built-in sample city: SUMO traffic on central Helsinki (OpenStreetMap) and generated networks, 1 h of
# 10 Hz Autoware perception logs (8 egos per network). `rotr-data build --out DIR` with no INPUT uses this.
recipe_version: 1
name: sample_world
source_type: autoware-mcap
licence: "ODbL-1.0 (© OpenStreetMap contributors) for the Helsinki network; CC0-1.0 (rotr synthetic sample city) for generated networks"
provenance: "rotr built-in sample city (Eclipse SUMO)"
sample_world:
  seed: 0
  duration_s: 3600
  helsinki: true
  generated_networks: 7
  egos_per_network: 8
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
