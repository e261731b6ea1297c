"""Intersection derivation shared by the map adapters (Lanelet2, AV2, ...); their geometry is
:mod:`rotr_data.geometry`."""
