# Lyft Level 5 Prediction dataset (l5kit zarr v2 + meta.json). No semantic map is read: without --map the
# events stage counts every candidate as no_map.
recipe_version: 1
name: lyft_l5
source_type: lyft-l5
licence: "CC BY-NC-SA 4.0 (Lyft Level 5 Prediction dataset terms; confirm before use beyond internal testing)"
provenance: "Lyft Level 5 Prediction Dataset (l5kit zarr)"
