"""Reading a model's predicted modes for :func:`rotr_data.viz.show.render_event` (the file format:
:func:`read_predictions`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq

from rotr_data.errors import InputError

PREDICTION_COLUMNS = ("event_id", "mode", "prob", "step", "x_map", "y_map", "sigma_x_map", "sigma_y_map", "rho")



def read_predictions(path: Path, event_id: str) -> list[dict[str, Any]]:
    """Read the predicted modes of ``event_id`` from a Parquet file written by the model package.

    Expected columns, one row per (event, mode, future step)::

        event_id     string   the event (DIR/events.parquet)
        mode         int      mode index within the event
        prob         float    mode probability (the same on every row of a mode); modes sum to ~1
        step         int      future step; only its order matters (rows are sorted by it)
        x_map        float    predicted position x, map frame (m)
        y_map        float    predicted position y, map frame (m)
        sigma_x_map  float    1-sigma std of x (m), map frame
        sigma_y_map  float    1-sigma std of y (m), map frame
        rho          float    correlation of x and y, in (-1, 1)

    Returns a list of modes sorted by descending probability, each
    ``{"mode", "prob", "xy" (S, 2) map m, "cov" (S, 2, 2) map m^2}``.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: predictions file not found")
    try:
        schema = pq.read_schema(p)
    except Exception as exc:  # pyarrow raises several types for non-Parquet input
        raise InputError(f"{p}: not a Parquet file ({exc})") from None
    missing = [c for c in PREDICTION_COLUMNS if c not in schema.names]
    if missing:
        raise InputError(f"{p}: predictions lack column(s) {missing}; expected {list(PREDICTION_COLUMNS)}")
    table = pq.read_table(p, columns=list(PREDICTION_COLUMNS), filters=[("event_id", "=", str(event_id))])
    if table.num_rows == 0:
        raise InputError(f"{p}: no predictions for event {event_id!r}")
    cols = {c: table.column(c).to_numpy(zero_copy_only=False) for c in PREDICTION_COLUMNS[1:]}
    modes = []
    for m in np.unique(cols["mode"]):
        rows = np.flatnonzero(cols["mode"] == m)
        rows = rows[np.argsort(cols["step"][rows], kind="stable")]
        sx, sy, rho = (cols[k][rows].astype(np.float64) for k in ("sigma_x_map", "sigma_y_map", "rho"))
        cov = np.stack([np.stack([sx * sx, rho * sx * sy], -1), np.stack([rho * sx * sy, sy * sy], -1)], -2)
        xy = np.stack([cols["x_map"][rows], cols["y_map"][rows]], -1).astype(np.float64)
        modes.append({"mode": int(m), "prob": float(cols["prob"][rows].max()), "xy": xy, "cov": cov})
    modes.sort(key=lambda d: (-d["prob"], d["mode"]))
    return modes
