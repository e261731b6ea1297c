# INTERACTION dataset recordings (recorded_trackfiles/<scenario>/vehicle_tracks_NNN.csv + maps/<scenario>.osm).
# The real dataset is distributed under its own non-commercial licence (interaction-dataset.com); the
# format-test sample in ../shared/data/interaction is BSD-3-Clause (the dataset's code repository).
recipe_version: 1
name: interaction
source_type: interaction
licence: "INTERACTION dataset licence (non-commercial research use)"
provenance: "INTERACTION dataset (track CSV + Lanelet2 map, UTM about (0, 0))"
