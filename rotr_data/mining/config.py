"""Event-mining settings (``events:`` in a recipe) and the nanosecond unit the mining counts time in."""

from __future__ import annotations

from typing import Annotated, ClassVar, Literal

import numpy as np
from pydantic import Field, model_validator

from rotr_data.configmodel import NonNegativeFloat, PositiveFloat, StrictConfig
from rotr_data.errors import ConfigError

NS = 1_000_000_000

class EventsConfig(StrictConfig):
    """Event-mining settings (``events:`` in a recipe). Times in seconds, distances in metres.

    A strict model (:mod:`rotr_data.configmodel`): wrong types, unknown keys and impossible values are a
    :class:`ConfigError` naming the field and the value."""

    section: ClassVar[str] = "events"

    history_s: PositiveFloat = 2.5
    history_hz: PositiveFloat = 2.0
    future_s: PositiveFloat = 5.0
    future_hz: PositiveFloat = 1.0
    window_s: PositiveFloat = 7.5
    tolerance_s: PositiveFloat = 0.05
    interpolate: bool = False
    max_gap_s: PositiveFloat = 0.25
    """With ``interpolate``: the largest gap between the bracketing rows that may be bridged."""
    targets_per_window: Literal["all", "one"] = "all"
    """``all`` keeps every qualifying vehicle; ``one`` keeps the one nearest an intersection (ties: smallest
    event_id), reproducing the paper's density of about one event per window."""
    radius_m: PositiveFloat = 20.0
    raster_extent_m: PositiveFloat = 50.0
    stationary_m: NonNegativeFloat = 2.0
    turn_deg: Annotated[float, Field(gt=0, lt=180)] = 30.0
    uturn_deg: Annotated[float, Field(gt=0, le=180)] = 150.0
    lane_change_m: PositiveFloat = 2.5

    @model_validator(mode="after")
    def _consistent(self) -> EventsConfig:
        if self.history_s + self.future_s > self.window_s + 1e-9:
            raise ConfigError(
                f"events.history_s + events.future_s ({self.history_s} + {self.future_s}) exceeds events.window_s "
                f"({self.window_s})"
            )
        if abs(self.history_s * self.history_hz - round(self.history_s * self.history_hz)) > 1e-9:
            raise ConfigError("events.history_s * events.history_hz must be a whole number of frames, got "
                              f"{self.history_s} * {self.history_hz}")
        if abs(self.future_s * self.future_hz - round(self.future_s * self.future_hz)) > 1e-9:
            raise ConfigError("events.future_s * events.future_hz must be a whole number of steps, got "
                              f"{self.future_s} * {self.future_hz}")
        if self.uturn_deg <= self.turn_deg:
            raise ConfigError(f"events.uturn_deg ({self.uturn_deg}) must exceed events.turn_deg ({self.turn_deg})")
        return self

    @property
    def history_offsets_ns(self) -> np.ndarray:
        """Offsets of the history frames from t0, ascending, ending at 0 (ns). Default: 6 frames."""
        n = round(self.history_s * self.history_hz)
        return np.round(-np.arange(n, -1, -1) / self.history_hz * NS).astype(np.int64)

    @property
    def future_offsets_ns(self) -> np.ndarray:
        """Offsets of the future control points from t0 (ns). Default: 1 … 5 s."""
        n = round(self.future_s * self.future_hz)
        return np.round(np.arange(1, n + 1) / self.future_hz * NS).astype(np.int64)
