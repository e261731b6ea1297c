"""The built-in sample world: a procedurally generated, deterministic town (Lanelet2 map) with simulated
traffic, pedestrians, traffic lights and an ego vehicle's perception, written as Autoware MCAP logs."""

from __future__ import annotations

from .generate import SampleWorldConfig, SampleWorldResult, generate_sample_world

__all__ = ["SampleWorldConfig", "SampleWorldResult", "generate_sample_world"]
