# Two minutes of the sample city on one small generated network, for tests and quick looks.
recipe_version: 1
name: sample_world_tiny
source_type: autoware-mcap
licence: "CC0-1.0 (rotr synthetic sample city)"
provenance: "rotr built-in sample city (tiny)"
sample_world:
  seed: 0
  duration_s: 120
  helsinki: false
  generated_networks: 1
  generated_iterations: [40, 40]
  egos_per_network: 2
  warmup_s: 180
  ego_spread_m: 200
  meter_halted_share: 0.35
  vehicles_per_lane_km_h: 110
ingest:
  allow_partial: false
split:
  val_fraction: 0.1
