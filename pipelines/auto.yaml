# Mixed inputs: each input's source type is detected (.mcap, .osm, AV2 log folders).
recipe_version: 1
name: auto
source_type: null
licence: "unknown (mixed inputs: see each source's provenance tag)"
provenance: "mixed inputs"
