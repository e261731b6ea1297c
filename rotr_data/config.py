"""Declarative build recipes (``pipelines/*.yaml``) and their validation.

A recipe names the source type it expects, the licence/provenance tag carried to every output, the
sample-world generator settings (for the built-in recipe) and per-stage settings. Unknown keys and
impossible values are rejected with a :class:`ConfigError` that names the field.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from rotr_data.errors import ConfigError

RECIPE_VERSION = 1
SOURCE_TYPES = ("autoware-mcap", "lanelet2", "av2-sensor", "av2-motion", "interaction", "lyft-l5",
                "waymo-motion", "scenarionet")


def _from_dict(cls: type, data: dict[str, Any] | None, where: str) -> Any:
    data = dict(data or {})
    names = {f.name for f in fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f"{where}: unknown field(s) {unknown}; allowed: {sorted(names)}")
    return cls(**data)


@dataclass(frozen=True)
class AutowareTopicsConfig:
    """Topic names read from Autoware MCAP logs."""

    objects: str = "/perception/object_recognition/tracking/objects"
    signals: str = "/perception/traffic_light_recognition/traffic_signals"
    odometry: str = "/localization/kinematic_state"


@dataclass(frozen=True)
class IngestConfig:
    """Settings of the ingest stage."""

    topics: AutowareTopicsConfig = field(default_factory=AutowareTopicsConfig)
    allow_partial: bool = False
    """Keep what a truncated MCAP yields instead of failing the build."""
    map_origin_lat_lon: tuple[float, float] | None = None
    """Geodetic origin for Lanelet2 maps without local_x/local_y tags (deg); default: from the map."""

    @classmethod
    def from_dict(cls, data: dict[str, Any] | None) -> IngestConfig:
        data = dict(data or {})
        topics = _from_dict(AutowareTopicsConfig, data.pop("topics", None), "ingest.topics")
        origin = data.pop("map_origin_lat_lon", None)
        if origin is not None:
            if not (isinstance(origin, list | tuple) and len(origin) == 2):
                raise ConfigError("ingest.map_origin_lat_lon: expected [lat, lon]")
            lat, lon = float(origin[0]), float(origin[1])
            if not (-90 <= lat <= 90 and -180 <= lon <= 180):
                raise ConfigError(f"ingest.map_origin_lat_lon: {origin} is not a valid lat/lon")
            origin = (lat, lon)
        cfg = _from_dict(cls, {**data, "topics": topics, "map_origin_lat_lon": origin}, "ingest")
        if not isinstance(cfg.allow_partial, bool):
            raise ConfigError("ingest.allow_partial: expected true or false")
        return cfg


@dataclass(frozen=True)
class Recipe:
    """A build recipe."""

    name: str
    source_type: str | None
    """Expected source type, or None to auto-detect per input."""
    licence: str
    provenance: str
    sample_world: dict[str, Any] | None = None
    """SampleWorldConfig fields, for recipes that generate the sample world."""
    ingest: IngestConfig = field(default_factory=IngestConfig)
    events: dict[str, Any] = field(default_factory=dict)
    """EventsConfig fields (rotr_data.stages.events); defaults are the paper's."""
    split: dict[str, Any] = field(default_factory=dict)
    """SplitConfig fields (rotr_data.stages.split); defaults are the paper's."""
    rasterize: dict[str, Any] = field(default_factory=dict)
    """RasterConfig fields (rotr_data.raster.spec); defaults are the paper's."""
    recipe_version: int = RECIPE_VERSION

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def data_dir(name: str) -> Path:
    """A top-level data folder of the repository (``pipelines``, ``schemas``).

    In a source checkout or editable install it is the folder beside ``rotr_data/``; a wheel ships it as
    the package ``rotr_data.<name>``.
    """
    here = Path(__file__).resolve().parent.parent / name
    if here.is_dir():
        return here
    return Path(str(resources.files(f"rotr_data.{name}")))


def builtin_recipe_path(name: str) -> Path:
    """Path of a recipe shipped in ``pipelines/``."""
    base = data_dir("pipelines")
    p = base / f"{name}.yaml"
    if not p.exists():
        avail = sorted(q.stem for q in base.glob("*.yaml"))
        raise ConfigError(f"recipe {name!r} not found; built-in recipes: {avail}")
    return p


def load_recipe(name_or_path: str | Path) -> Recipe:
    """Load a recipe by built-in name (``sample_world``) or by path to a YAML file."""
    p = Path(name_or_path)
    if not (p.suffix in (".yaml", ".yml") and p.exists()):
        p = builtin_recipe_path(str(name_or_path))
    try:
        data = yaml.safe_load(p.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f"{p}: unreadable recipe: {exc}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{p}: a recipe must be a mapping")
    return recipe_from_dict(data, where=str(p))


def recipe_from_dict(data: dict[str, Any], *, where: str = "recipe") -> Recipe:
    data = dict(data)
    version = data.get("recipe_version", RECIPE_VERSION)
    if version != RECIPE_VERSION:
        raise ConfigError(f"{where}: recipe_version {version!r} unsupported (expected {RECIPE_VERSION})")
    st = data.get("source_type")
    if st is not None and st not in SOURCE_TYPES:
        raise ConfigError(f"{where}: source_type {st!r} is not one of {list(SOURCE_TYPES)}")
    ingest = IngestConfig.from_dict(data.pop("ingest", None))
    for key in ("name", "licence"):
        if key not in data:
            raise ConfigError(f"{where}: missing field {key!r}")
    data.setdefault("provenance", "")
    # Validate now so that a bad recipe fails before any work starts; keep the plain dicts.
    from rotr_data.raster.spec import RasterConfig
    from rotr_data.stages.events import EventsConfig
    from rotr_data.stages.split import SplitConfig

    EventsConfig.from_dict(data.get("events"))
    SplitConfig.from_dict(data.get("split"))
    RasterConfig.from_dict(data.get("rasterize"))
    for key in ("events", "split", "rasterize"):
        data[key] = dict(data.get(key) or {})
    return _from_dict(Recipe, {**data, "ingest": ingest}, where)
