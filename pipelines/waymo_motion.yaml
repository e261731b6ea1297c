# Waymo Open Motion Dataset scenario TFRecords (one log and one map per Scenario record), read without TensorFlow.
# The data is under the Waymo Open Dataset License for Non-Commercial Use: keep it and anything derived out of
# published artefacts.
recipe_version: 1
name: waymo_motion
source_type: waymo-motion
licence: "Waymo Open Dataset License for Non-Commercial Use"
provenance: "Waymo Open Motion Dataset (scenario protos)"
