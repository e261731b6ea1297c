# A few minutes of the sample world, for tests and quick looks.
recipe_version: 1
name: sample_world_tiny
source_type: autoware-mcap
licence: "CC0-1.0 (rotr synthetic sample world)"
provenance: "rotr built-in sample world (tiny)"
sample_world:
  seed: 0
  duration_s: 120
  log_duration_s: 60
  legacy_autoware: false
ingest:
  allow_partial: false
