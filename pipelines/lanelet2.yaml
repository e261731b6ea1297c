# Lanelet2 OSM maps on their own (no logs).
recipe_version: 1
name: lanelet2
source_type: lanelet2
licence: "unknown (set the licence of your map here)"
provenance: "Lanelet2 OSM map"
ingest:
  map_origin_lat_lon: null
