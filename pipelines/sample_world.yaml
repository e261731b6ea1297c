# Built-in sample world: a procedurally generated town, 1 h of 10 Hz Autoware perception logs.
# `rotr-data build --out DIR` with no INPUT uses this recipe.
recipe_version: 1
name: sample_world
source_type: autoware-mcap
licence: "CC0-1.0 (rotr synthetic sample world)"
provenance: "rotr built-in sample world"
sample_world:
  seed: 0
  duration_s: 3600
  log_duration_s: 600
  legacy_autoware: false
ingest:
  allow_partial: false
