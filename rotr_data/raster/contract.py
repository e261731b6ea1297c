"""The raster contract: the raster settings a model depends on, written once.

A dataset's ``manifest.json`` (``stages.rasterize``) fixes them (:class:`rotr_data.shards.DatasetInfo` holds one
:class:`RasterContract`); a checkpoint records the contract of the data it was trained on (``dataset.raster`` in
``rotr_model`` checkpoints), and a dataset evaluated or fine-tuned with that checkpoint must have the same one
(:meth:`RasterContract.mismatches`).
"""

from __future__ import annotations

from dataclasses import astuple, dataclass, fields
from typing import Any


@dataclass(frozen=True)
class RasterContract:
    """Raster geometry of a dataset, as a model sees it (defaults: the paper's 6 x 20 x 128 px, 50 m, 5 x 1 s).

    Values are kept as the manifest gives them (its own checks are :func:`rotr_data.shards.read_dataset_info`'s).
    """

    history_frames: int = 6
    channels: int = 20
    size_px: int = 128
    extent_m: float = 50.0
    future_steps: int = 5
    future_dt_s: float = 1.0
    grid_cells: int = 64
    grid_forward_offset_m: float = 0.0
    """With ``align: heading``: the output grid's centre this far ahead of the target (m)."""
    align: str = "map"
    """``map`` or ``heading`` (:class:`rotr_data.raster.spec.RasterConfig`)."""

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        """The contract's field names, in order (the keys of :meth:`to_record`)."""
        return tuple(f.name for f in fields(cls))

    @classmethod
    def of(cls, info: Any) -> RasterContract:
        """The contract of ``info``: its ``raster`` attribute, or one built from its attributes of the same
        names (those it lacks take the defaults)."""
        own = getattr(info, "raster", None)
        if isinstance(own, RasterContract):
            return own
        return cls(**{k: getattr(info, k) for k in cls.field_names() if hasattr(info, k)})

    def to_record(self) -> dict[str, Any]:
        """JSON-able dict, floats as Python floats (the ``raster`` record of a checkpoint)."""
        return {k: (float(v) if isinstance(v, float) else v) for k, v in zip(self.field_names(), astuple(self))}

    def mismatches(self, record: dict[str, Any]) -> list[str]:
        """``"key: checkpoint V, dataset W"`` for every setting of ``record`` (a trained-on contract's
        :meth:`to_record`, possibly from an older rotr with fewer keys) that differs from this (the dataset's)
        contract; numbers compare within 1e-9, keys this contract does not have are skipped."""
        diffs = []
        for k, v in record.items():
            got = getattr(self, k, None)
            if got is None:
                continue
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                same = abs(float(got) - float(v)) <= 1e-9
            else:
                same = got == v
            if not same:
                diffs.append(f"{k}: checkpoint {v!r}, dataset {got!r}")
        return diffs


__all__ = ["RasterContract"]
