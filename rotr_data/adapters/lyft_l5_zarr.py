"""The l5kit zarr v2 store of a Lyft Level 5 Prediction dataset (:mod:`.lyft_l5`): detection, opening with
its arrays and fields checked, missing or damaged chunks found before zarr would read them, row reads whose
errors name the rows and chunks, interval checks and the store's digest."""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import numpy as np

from rotr_data.canonical.io import sha256_file
from rotr_data.errors import InputError

ARRAYS = ("scenes", "frames", "agents", "traffic_light_faces")
FIELDS = {
    "scenes": ("frame_index_interval",),
    "frames": ("timestamp", "agent_index_interval", "traffic_light_faces_index_interval", "ego_translation",
               "ego_rotation"),
    "agents": ("centroid", "extent", "yaw", "velocity", "track_id", "label_probabilities"),
    "traffic_light_faces": ("face_id", "traffic_light_id", "traffic_light_face_status"),
}


def is_lyft_zarr(p: Path) -> bool:
    """A zarr v2 group folder with l5kit's four arrays."""
    return p.is_dir() and (p / ".zgroup").is_file() and all((p / a / ".zarray").is_file() for a in ARRAYS[:3])


def open_group(path: Path) -> Any:
    """The zarr v2 group at ``path``, its arrays, their fields and chunks checked (InputError otherwise)."""
    try:
        import zarr  # local: zarr is heavy
    except ImportError:  # pragma: no cover - a declared dependency
        raise InputError("reading Lyft L5 needs the 'zarr' package (zarr>=2.18,<3)") from None
    if int(zarr.__version__.split(".")[0]) >= 3:
        raise InputError(f"zarr {zarr.__version__} cannot read l5kit's zarr v2 stores; install 'zarr>=2.18,<3'")
    try:
        g = zarr.open_group(str(path), mode="r")
    except Exception as exc:  # zarr raises unrelated types
        raise InputError(f"{path}: not a readable zarr v2 group: {exc}") from None
    for name in ARRAYS:
        try:
            present = name in g
            arr = g[name] if present else None
        except Exception as exc:  # malformed .zarray/.zattrs: zarr raises JSON, Unicode and value errors
            raise InputError(f"{path}/{name}: unreadable zarr array metadata: {type(exc).__name__}: {exc}") from None
        if arr is None:
            raise InputError(f"{path}: zarr group has no '{name}' array")
        fields = arr.dtype.names or ()
        missing = [f for f in FIELDS[name] if f not in fields]
        if missing:
            raise InputError(f"{path}/{name}: missing field(s) {missing}; has {list(fields)}")
        try:
            check_chunks(arr, f"{path}/{name}")
        except InputError:
            raise
        except Exception as exc:  # inconsistent .zarray (zero or mismatched chunk sizes): zarr's own errors
            raise InputError(f"{path}/{name}: inconsistent zarr array metadata: {type(exc).__name__}: {exc}") \
                from None
    return g


def check_chunks(arr: Any, where: str) -> None:
    """Raise InputError when a chunk of a 1-D zarr array is absent from its store."""
    if arr.ndim != 1:
        raise InputError(f"{where}: expected a 1-D array, got shape {arr.shape}")
    prefix = f"{arr.path}/" if arr.path else ""
    if arr.nchunks_initialized != arr.nchunks:
        for i in range(arr.nchunks):
            if f"{prefix}{i}" not in arr.store:
                lo, hi = i * arr.chunks[0], min((i + 1) * arr.chunks[0], arr.shape[0])
                raise InputError(f"{where}: chunk {i} (rows {lo}..{hi - 1}) is missing from the store "
                                 f"({arr.nchunks - arr.nchunks_initialized} of {arr.nchunks} chunks missing)")
    codec = arr.compressor.get_config() if arr.compressor is not None else {}
    if codec.get("id") == "blosc":
        # c-blosc trusts the sizes in a chunk's 16-byte header: a damaged header can crash the process when
        # the chunk is decompressed, so each header is checked against the array first.
        full = arr.chunks[0] * arr.dtype.itemsize
        for i in range(arr.nchunks):
            data = arr.store[f"{prefix}{i}"]
            check_blosc_header(bytes(data[:16]), len(data), full, f"{where}: chunk {i}")


def check_blosc_header(head: bytes, size: int, nbytes_expected: int, where: str) -> None:
    """The blosc header of a chunk: version, versionlz, flags, typesize, then nbytes, blocksize, cbytes (u32)."""
    if len(head) < 16:
        raise InputError(f"{where}: corrupt blosc chunk ({size} bytes, shorter than its header)")
    version, _vlz, _flags, typesize = head[0], head[1], head[2], head[3]
    nbytes, blocksize, cbytes = np.frombuffer(head, "<u4", 3, 4).tolist()
    bad = []
    if version == 0 or version > 4:
        bad.append(f"version {version}")
    if nbytes != nbytes_expected:
        bad.append(f"{nbytes} uncompressed bytes, expected {nbytes_expected}")
    if cbytes != size:
        bad.append(f"{cbytes} compressed bytes in the header, {size} in the store")
    if not 0 < blocksize <= max(nbytes, 1) or typesize == 0:
        bad.append(f"block size {blocksize}, type size {typesize}")
    if bad:
        raise InputError(f"{where}: corrupt blosc chunk header ({'; '.join(bad)})")


def read_rows(arr: Any, lo: int, hi: int, where: str) -> np.ndarray:
    """Rows ``lo:hi`` of ``arr``; a chunk that does not decode is an InputError naming the rows and chunks."""
    try:
        return arr[lo:hi]
    except Exception as exc:  # codec errors vary
        c0, c1 = lo // arr.chunks[0], max(lo, hi - 1) // arr.chunks[0]
        raise InputError(f"{where}: cannot decode rows {lo}..{hi - 1} (chunks {c0}..{c1}): {exc}") from None


def check_intervals(iv: np.ndarray, n: int, where: str, what: str) -> None:
    """Intervals ``iv`` (R, 2) [start, end) must lie in [0, n] and follow one another without gaps."""
    bad = np.flatnonzero((iv[:, 0] > iv[:, 1]) | (iv[:, 0] < 0) | (iv[:, 1] > n))
    if len(bad):
        raise InputError(f"{where}: row {int(bad[0])}: {what} {iv[bad[0]].tolist()} outside [0, {n}]")
    gap = np.flatnonzero(iv[1:, 0] != iv[:-1, 1])
    if len(gap):
        raise InputError(f"{where}: rows {int(gap[0])}/{int(gap[0]) + 1}: {what} not contiguous")



def zarr_digest(folder: Path) -> str:
    """sha256 over (relative path, sha256) of every file of a zarr folder, sorted (hidden .z* files included)."""
    h = hashlib.sha256()
    for p in sorted(q for q in Path(folder).rglob("*") if q.is_file()):
        h.update(str(p.relative_to(folder)).encode() + b"\0" + sha256_file(p).encode() + b"\n")
    return h.hexdigest()
