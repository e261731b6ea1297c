"""Struct-of-arrays containers over the canonical tables.

Each container holds one numpy array per column, all of length ``N`` (rows), with dtypes matching the
table spec: ``float64`` positions, ``float32`` motion/extent/covariance, ``int64`` nanosecond times,
``uint16`` masks and ``object`` arrays of ``str`` for ids and labels. ``to_arrow``/``from_arrow``
convert losslessly to the persisted form.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any, ClassVar, TypeVar

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from rotr_data.canonical.spec import TableSpec
from rotr_data.canonical.tables import EGO, TRACKS, TRAFFIC_LIGHTS
from rotr_data.geometry.se2 import wrap_angle

T = TypeVar("T", bound="_SoA")


def _np_dtype(t: pa.DataType) -> Any:
    if pa.types.is_string(t) or pa.types.is_large_string(t) or pa.types.is_list(t):
        return object
    return t.to_pandas_dtype()


def full_object(n: int, value: Any) -> np.ndarray:
    """``np.full(n, value, dtype=object)`` holding ``value`` itself on every row. (``np.full`` converts a str
    fill value to a numpy string array first and then makes one new str per row: ~30x slower on 500k rows.)"""
    out = np.empty(n, dtype=object)
    out[:] = value
    return out


def _string_array(values: np.ndarray, type_: pa.DataType) -> pa.Array:
    """``pa.array(values, type_)`` for an object array of str; a column holding one str on every row (a log id)
    is repeated by pyarrow instead of converted row by row. A few rows are probed by identity first, so other
    columns cost one small gather."""
    n = len(values)
    if n > 16:
        v0 = values[0]
        probe = values[np.linspace(0, n - 1, 16).astype(np.intp)]
        if type(v0) is str and all(p is v0 for p in probe):
            try:
                same = bool(np.all(values == v0))
            except (TypeError, ValueError):  # elements that do not compare to a str (the conversion names them)
                same = False
            if same:
                return pa.repeat(pa.scalar(v0, type_), n)
    return pa.array(values, type=type_, from_pandas=False)


def _string_column(col: pa.ChunkedArray) -> np.ndarray:
    """Object array of ``str`` sharing one Python object per distinct value (ids and labels repeat a lot;
    creating one ``str`` per row dominates reading otherwise)."""
    if len(col) == 0:
        return np.zeros(0, dtype=object)
    arr = col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col
    enc = arr if pa.types.is_dictionary(arr.type) else arr.dictionary_encode()
    uniq = np.asarray(enc.dictionary.to_pylist(), dtype=object)
    idx = enc.indices.to_numpy(zero_copy_only=False)
    if enc.null_count:
        uniq = np.append(uniq, None)
        idx = np.where(np.isnan(idx.astype(np.float64)), len(uniq) - 1, idx).astype(np.int64)
    return uniq[idx]


def _list_column(col: pa.ChunkedArray) -> np.ndarray:
    """Object array of lists; rows with equal lists share one list object (as for strings)."""
    n = len(col)
    if n == 0:
        return np.zeros(0, dtype=object)
    arr = col.combine_chunks()
    if arr.null_count:
        return np.array([*arr.to_pylist(), None], dtype=object)[:-1]
    # Key each row by its joined values, decode each distinct list once.
    keys = pc.binary_join(arr, "\x1f").dictionary_encode()
    uniq_keys = keys.dictionary.to_pylist()
    uniq = np.empty(len(uniq_keys), dtype=object)
    for k, key in enumerate(uniq_keys):
        uniq[k] = key.split("\x1f") if key else []
    return uniq[keys.indices.to_numpy(zero_copy_only=False)]


class _SoA:
    SPEC: ClassVar[TableSpec]

    def __len__(self) -> int:
        return len(getattr(self, fields(self)[0].name))  # type: ignore[arg-type]

    @classmethod
    def empty(cls: type[T]) -> T:
        return cls(**{f.name: np.zeros(0, dtype=_np_dtype(f.type)) for f in cls.SPEC.fields})

    @classmethod
    def from_arrow(cls: type[T], table: pa.Table) -> T:
        cols: dict[str, np.ndarray] = {}
        for f in cls.SPEC.fields:
            col = table.column(f.name)
            if pa.types.is_list(f.type):
                cols[f.name] = _list_column(col)
            elif pa.types.is_string(f.type):
                cols[f.name] = _string_column(col)
            else:
                cols[f.name] = col.to_numpy()
        return cls(**cols)

    def to_arrow(self) -> pa.Table:
        arrays = []
        for f in self.SPEC.fields:
            values = getattr(self, f.name)
            if pa.types.is_list(f.type):
                arrays.append(pa.array(list(values), type=f.type))
            elif pa.types.is_string(f.type) and isinstance(values, np.ndarray) and values.dtype == object:
                arrays.append(_string_array(values, f.type))
            else:
                arrays.append(pa.array(values, type=f.type, from_pandas=False))
        return pa.Table.from_arrays(arrays, schema=self.SPEC.schema)

    def take(self: T, index: np.ndarray) -> T:
        return type(self)(**{f.name: getattr(self, f.name)[index] for f in fields(self)})  # type: ignore[arg-type]

    @classmethod
    def concat(cls: type[T], parts: list[T]) -> T:
        if not parts:
            return cls.empty()
        return cls(**{f.name: np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(cls)})  # type: ignore[arg-type]


@dataclass
class Tracks(_SoA):
    """Tracked objects, one row per (timestamp, track); see :data:`rotr_data.canonical.tables.TRACKS`.

    All arrays have shape ``(N,)``. Positions and yaw are float64 in the log's map frame (m, rad);
    velocity, acceleration, extent and covariance entries are float32 in SI units; unknown values are NaN
    with the matching :class:`~rotr_data.canonical.enums.FieldFlag` bit clear in both masks.
    """

    SPEC: ClassVar[TableSpec] = TRACKS

    log_id: np.ndarray
    timestamp_ns: np.ndarray
    track_id: np.ndarray
    object_class: np.ndarray
    source_label: np.ndarray
    existence_prob: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    z_m: np.ndarray
    yaw_rad: np.ndarray
    vx_mps: np.ndarray
    vy_mps: np.ndarray
    ax_mps2: np.ndarray
    ay_mps2: np.ndarray
    length_m: np.ndarray
    width_m: np.ndarray
    height_m: np.ndarray
    pos_cov_xx: np.ndarray
    pos_cov_xy: np.ndarray
    pos_cov_yy: np.ndarray
    vel_cov_xx: np.ndarray
    vel_cov_xy: np.ndarray
    vel_cov_yy: np.ndarray
    acc_cov_xx: np.ndarray
    acc_cov_xy: np.ndarray
    acc_cov_yy: np.ndarray
    measured_mask: np.ndarray
    derived_mask: np.ndarray

    def cov_frobenius(self, prefix: str) -> np.ndarray:
        """Frobenius norm ``||Sigma||_F`` of the ``pos``/``vel``/``acc`` covariance, shape (N,), float32."""
        xx = getattr(self, f"{prefix}_cov_xx")
        xy = getattr(self, f"{prefix}_cov_xy")
        yy = getattr(self, f"{prefix}_cov_yy")
        return np.sqrt(xx * xx + 2.0 * xy * xy + yy * yy).astype(np.float32)


@dataclass
class EgoPoses(_SoA):
    """Ego poses, shape ``(N,)`` per array; positions float64 (m, map frame), quaternion map<-ego."""

    SPEC: ClassVar[TableSpec] = EGO

    log_id: np.ndarray
    timestamp_ns: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    z_m: np.ndarray
    qw: np.ndarray
    qx: np.ndarray
    qy: np.ndarray
    qz: np.ndarray
    yaw_rad: np.ndarray
    vx_mps: np.ndarray
    vy_mps: np.ndarray


@dataclass
class TrafficLightStates(_SoA):
    """Traffic-light observations, shape ``(N,)``; ``lane_ids`` holds a list of str per row."""

    SPEC: ClassVar[TableSpec] = TRAFFIC_LIGHTS

    log_id: np.ndarray
    timestamp_ns: np.ndarray
    signal_id: np.ndarray
    lane_ids: np.ndarray
    state: np.ndarray
    source_state: np.ndarray


def yaw_from_quaternion(qw: np.ndarray, qx: np.ndarray, qy: np.ndarray, qz: np.ndarray) -> np.ndarray:
    """Yaw (rotation about z, CCW) of unit quaternions, wrapped to (-pi, pi]."""
    siny = 2.0 * (qw * qz + qx * qy)
    cosy = 1.0 - 2.0 * (qy * qy + qz * qz)
    return wrap_angle(np.arctan2(siny, cosy))
