# Argoverse 2 Sensor Dataset logs (one folder per log with annotations, ego poses and the map archive).
recipe_version: 1
name: av2_sensor
source_type: av2-sensor
licence: "CC BY-NC-SA 4.0 (Argoverse 2 terms of use; non-commercial)"
provenance: "Argoverse 2 Sensor Dataset"
