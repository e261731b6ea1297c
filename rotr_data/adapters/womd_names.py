"""WOMD vocabulary shared by the sources that carry WOMD data: the Waymo Open Motion adapter
(:mod:`rotr_data.adapters.waymo_motion`, from the protos) and ScenarioNet conversions of WOMD
(:mod:`rotr_data.adapters.scenarionet`, from the pickles). Kept apart so that neither adapter imports the other
(ScenarioNet then works without the ``waymo`` extra)."""

from __future__ import annotations

WOMD_LIGHT_MAP: dict[str, str] = {
    "LANE_STATE_GO": "go", "LANE_STATE_ARROW_GO": "go",
    "LANE_STATE_CAUTION": "yield", "LANE_STATE_ARROW_CAUTION": "yield",
    "LANE_STATE_FLASHING_CAUTION": "yield", "LANE_STATE_FLASHING_STOP": "yield",
    "LANE_STATE_STOP": "stop", "LANE_STATE_ARROW_STOP": "stop",
    "LANE_STATE_UNKNOWN": "unknown",
}
"""WOMD lane signal state name -> canonical TrafficLightState value (other values: unknown)."""

__all__ = ["WOMD_LIGHT_MAP"]
