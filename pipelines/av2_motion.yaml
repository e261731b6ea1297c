# Argoverse 2 Motion Forecasting scenarios (one folder per scenario: scenario_<id>.parquet + log_map_archive_<id>.json).
recipe_version: 1
name: av2_motion
source_type: av2-motion
licence: "CC BY-NC-SA 4.0 (Argoverse 2 terms of use; non-commercial)"
provenance: "Argoverse 2 Motion Forecasting Dataset"
