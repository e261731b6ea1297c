"""The events table (one row per (window, target)), its maneuver labels and rejection reasons, and the stable
event ids."""

from __future__ import annotations

import hashlib

import numpy as np
import pyarrow as pa

from rotr_data.canonical.spec import FieldSpec, TableSpec

MANEUVERS = ("straight", "left", "right", "uturn", "stationary", "lane_change")
REJECT_REASONS = ("not_vehicle", "incomplete_history", "incomplete_future", "far_from_intersection", "capped",
                  "no_map")

EVENTS = TableSpec(
    name="events",
    version=2,
    description="One row per (window, target): the prediction time t0 and the target vehicle. "
    "v2 added accel_lon_mps2 (v1 tables are migrated on read with it NaN).",
    sort_by=("log_id", "t0_ns", "track_id"),
    fields=(
        FieldSpec("event_id", pa.string(), "", "sha256(log_id, t0_ns, track_id)[:16] hex: stable, not a row number"),
        FieldSpec("log_id", pa.string(), "", "Log identifier"),
        FieldSpec("map_id", pa.string(), "", "Map identifier"),
        FieldSpec("intersection_id", pa.string(), "", "Nearest intersection (global id map_id/intersection_id)"),
        FieldSpec("split", pa.string(), "", "train, val or test; empty before the split stage"),
        FieldSpec("t0_ns", pa.int64(), "ns", "Prediction time (end of history)"),
        FieldSpec("track_id", pa.string(), "", "Target track id"),
        FieldSpec("object_class", pa.string(), "", "Target class at t0"),
        FieldSpec("distance_m", pa.float32(), "m", "Distance from the target centre to the intersection polygon at t0"),
        FieldSpec("speed_mps", pa.float32(), "m/s", "Target speed at t0"),
        FieldSpec("accel_mps2", pa.float32(), "m/s^2", "Target acceleration magnitude at t0 (NaN if unknown)"),
        FieldSpec("accel_lon_mps2", pa.float32(), "m/s^2",
                  "Signed longitudinal acceleration at t0: the acceleration along the direction of the velocity "
                  "(the t0 heading below 0.5 m/s); negative = braking; NaN if unknown (and in migrated v1 tables)"),
        FieldSpec("maneuver", pa.string(), "", "Maneuver derived from the future", allowed=MANEUVERS),
        FieldSpec("n_agents", pa.int32(), "", "Other agents within the raster extent at t0"),
        FieldSpec("tl_state", pa.string(), "", "Traffic-light state of the target's lane at t0; empty if none"),
        FieldSpec("licence", pa.string(), "", "Licence tag of the source log"),
    ),
    # v1 -> v2 added accel_lon_mps2; a v1 table lacks the velocity and acceleration vectors, so it is unknown.
    migrations={1: lambda t: t.append_column("accel_lon_mps2", pa.array(np.full(t.num_rows, np.nan, np.float32)))},
)


def event_ids(log_id: str, t0_ns: np.ndarray, track_id: np.ndarray) -> np.ndarray:
    """Stable event ids: the first 16 hex digits of sha256("log_id|t0_ns|track_id")."""
    return np.array(
        [hashlib.sha256(f"{log_id}|{int(t)}|{k}".encode()).hexdigest()[:16] for t, k in zip(t0_ns, track_id)],
        dtype=object,
    )
