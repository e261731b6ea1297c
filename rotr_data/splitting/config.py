"""Split settings (``split:`` in a recipe) and the persisted intersection -> split registry table."""

from __future__ import annotations

from typing import Annotated, ClassVar, Literal

import pyarrow as pa
from pydantic import BeforeValidator, Field, model_validator

from rotr_data.canonical.spec import FieldSpec, TableSpec
from rotr_data.configmodel import PositiveInt, StrictConfig, StrTuple, seq_to_tuple
from rotr_data.errors import ConfigError

SPLITS = ("train", "val", "test")


class SplitConfig(StrictConfig):
    """Split settings (``split:`` in a recipe); a strict model (:mod:`rotr_data.configmodel`)."""

    section: ClassVar[str] = "split"

    seed: Annotated[int, Field(ge=0)] = 0
    cap: PositiveInt = 5000
    test_fraction: Annotated[float, Field(gt=0, lt=1)] = 0.126
    val_fraction: Annotated[float, Field(ge=0, lt=1)] = 0.0
    tolerance: Annotated[float, Field(ge=0, lt=1)] = 0.02
    """Warn when the achieved test (or validation) fraction is further than this from its target."""
    group_by: Literal["intersection", "log"] = "intersection"
    test_intersections: StrTuple = ()
    """Global intersection ids (``map_id/intersection_id``) pinned to test; a list in YAML."""
    stratify_by: Annotated[tuple[Literal["control", "source"], ...], BeforeValidator(seq_to_tuple)] = ()
    """Split each stratum separately: ``control`` (the intersection's control type) and/or ``source`` (the
    events' licence tag, i.e. the source network), so that train, val and test see the same mix."""

    @model_validator(mode="after")
    def _consistent(self) -> SplitConfig:
        if self.val_fraction + self.test_fraction >= 1.0:
            raise ConfigError(f"split.val_fraction: must lie in [0, 1 - test_fraction), got {self.val_fraction!r} "
                              f"with test_fraction {self.test_fraction!r}")
        bad = [i for i in self.test_intersections if "/" not in i.strip("/")]
        if bad:
            raise ConfigError(f"split.test_intersections: {bad[0]!r} is not a global intersection id "
                              "(map_id/intersection_id)")
        if len(set(self.stratify_by)) != len(self.stratify_by):
            raise ConfigError(f"split.stratify_by: repeats a key, got {list(self.stratify_by)!r}")
        return self


REGISTRY = TableSpec(
    name="split_registry",
    version=1,
    description="Intersection -> split assignments of a dataset, reused by rebuilds.",
    sort_by=("intersection_id",),
    fields=(
        FieldSpec("intersection_id", pa.string(), "", "Global intersection id map_id/intersection_id"),
        FieldSpec("split", pa.string(), "", "Assigned split", allowed=SPLITS),
    ),
)
