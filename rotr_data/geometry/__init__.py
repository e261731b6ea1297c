"""Plane geometry shared by the pipeline, each helper written once (import the submodules; this package
imports nothing, so that its numpy-only modules stay cheap to import):

* :mod:`.se2`: angles, rotations and rigid transforms of the plane (frames, oriented boxes);
* :mod:`.polyline`: arc lengths, resampling, projection, normals and headings of polylines (numpy only);
* :mod:`.distance`: exact point-to-polyline distances and ray-to-ring exits, vectorized (numpy only);
* :mod:`.ragged`: ragged (points, offsets) arrays;
* :mod:`.polygon`: shapely polygons and linestrings (lane footprints, make-valid repair, overlaps).

All inputs are float64 metres in one frame unless a function says otherwise.
"""
