"""Declarative build recipes (``pipelines/*.yaml``) and their validation.

A recipe names the source type it expects, the licence/provenance tag carried to every output, the
sample-world generator settings (for the built-in recipe) and per-stage settings. Every section is a
strict pydantic model (:mod:`rotr_data.configmodel`): wrong types, unknown keys and impossible values are
rejected with a :class:`ConfigError` that names the field and the value.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal

import yaml
from pydantic import BeforeValidator, Field, PrivateAttr, ValidationInfo, field_validator, model_validator

from rotr_data.adapters.registry import SOURCE_TYPES  # every source type, in registry order: the CLI's choices
from rotr_data.configmodel import StrictConfig, seq_to_tuple
from rotr_data.errors import ConfigError
from rotr_data.mining.config import EventsConfig
from rotr_data.raster.spec import RasterConfig
from rotr_data.splitting.config import SplitConfig

RECIPE_VERSION = 1
NonEmptyStr = Annotated[str, Field(min_length=1)]


class AutowareTopicsConfig(StrictConfig):
    """Topic names read from Autoware MCAP logs."""

    section: ClassVar[str] = "ingest.topics"

    objects: NonEmptyStr = "/perception/object_recognition/tracking/objects"
    signals: NonEmptyStr = "/perception/traffic_light_recognition/traffic_signals"
    odometry: NonEmptyStr = "/localization/kinematic_state"


LatLon = Annotated[tuple[Annotated[float, Field(ge=-90, le=90)], Annotated[float, Field(ge=-180, le=180)]],
                   BeforeValidator(seq_to_tuple)]


class IngestConfig(StrictConfig):
    """Settings of the ingest stage."""

    section: ClassVar[str] = "ingest"

    topics: AutowareTopicsConfig = AutowareTopicsConfig()
    allow_partial: bool = False
    """Keep what a truncated MCAP yields instead of failing the build."""
    map_origin_lat_lon: LatLon | None = None
    """Geodetic origin for Lanelet2 maps without local_x/local_y tags (deg); default: from the map."""
    map_frame_id: Annotated[str, Field(min_length=1, pattern=r"^[A-Za-z0-9_.:-]+$")] | None = None
    """Declared identity of the local frame of Lanelet2 ``local_x``/``local_y`` maps that have no geodetic
    anchor (no ``map_projector_info.yaml``, placeholder lat/lon): maps with one frame id are one metric
    frame, so the same junction in two map versions is one place for the split."""


STAGE_SECTIONS = ("events", "split", "rasterize")
"""Recipe sections recorded in the manifest as written (defaults left out), validated by their stage's model."""


def _section_mapping(value: Any, info: ValidationInfo) -> Any:
    """A stage section is a mapping (or its config); anything else is refused as a plain mapping field is."""
    if value is None or isinstance(value, (dict, StrictConfig)):
        return value
    raise ValueError("Input should be a valid dictionary")


class Recipe(StrictConfig):
    """A build recipe. Each stage section is its stage's strict config, validated once when the recipe is
    loaded; the sections as written (:meth:`given`) are what the manifest records."""

    section: ClassVar[str] = ""

    name: NonEmptyStr
    source_type: str | None = None
    """Expected source type (one of :data:`SOURCE_TYPES`), or None to auto-detect per input."""
    licence: NonEmptyStr
    provenance: str = ""
    sample_world: dict[str, Any] | None = None
    """SampleWorldConfig fields, for recipes that generate the sample world."""
    ingest: IngestConfig = IngestConfig()
    events: EventsConfig = EventsConfig()
    """The events stage's config; defaults are the paper's."""
    split: SplitConfig = SplitConfig()
    """The split stage's config; defaults are the paper's."""
    rasterize: RasterConfig = RasterConfig()
    """The normalize and rasterize stages' raster config; defaults are the paper's."""
    recipe_version: Literal[1] = RECIPE_VERSION
    _given: dict[str, dict[str, Any]] = PrivateAttr(default_factory=dict)

    _sections_are_mappings = field_validator(*STAGE_SECTIONS, mode="before")(_section_mapping)

    @field_validator("source_type")
    @classmethod
    def _known_source(cls, v: str | None) -> str | None:
        if v is not None and v not in SOURCE_TYPES:
            raise ValueError(f"must be one of {list(SOURCE_TYPES)}")
        return v

    @model_validator(mode="wrap")
    @classmethod
    def _keep_given(cls, data: Any, handler: Any) -> Any:
        recipe = handler(data)
        given = {}
        for sec in STAGE_SECTIONS:
            v = data.get(sec) if isinstance(data, dict) else None
            given[sec] = (v.model_dump(mode="json", exclude_unset=True) if isinstance(v, StrictConfig)
                          else dict(v or {}))
        object.__setattr__(recipe, "_given", given)
        return recipe

    def given(self, sec: str) -> dict[str, Any]:
        """A stage section as the recipe wrote it (the fields it sets, values as given)."""
        return dict(self._given.get(sec, {}))

    def split_config(self, overrides: dict[str, Any] | None = None) -> SplitConfig:
        """The split config, with command-line ``overrides`` (which win over the recipe) validated with it."""
        if not overrides:
            return self.split
        return SplitConfig.from_dict({**self.given("split"), **overrides})

    def raster_config(self, overrides: dict[str, Any] | None = None) -> RasterConfig:
        """The raster config, with command-line ``overrides`` (which win over the recipe) validated with it."""
        if not overrides:
            return self.rasterize
        return RasterConfig.from_dict({**self.given("rasterize"), **overrides})

    def to_json(self) -> dict[str, Any]:
        """The recipe as the manifest records it: the stage sections as written, the rest with defaults."""
        out = super().to_json()
        out.update({sec: self.given(sec) for sec in STAGE_SECTIONS})
        return out


def data_dir(name: str) -> Path:
    """A top-level data folder of the repository (``pipelines``, ``schemas``).

    A wheel ships it inside the package, as ``rotr_data/<name>/``; in a source checkout or editable install it
    is the folder beside ``rotr_data/``. The package's own copy is looked for first: beside an installed
    ``rotr_data/`` lies ``site-packages/``, where another distribution's top-level ``pipelines`` may be. (Not
    ``importlib.resources``: a data folder without ``__init__.py`` is a namespace package, whose
    ``MultiplexedPath`` is no path.)
    """
    pkg = Path(__file__).resolve().parent
    inside = pkg / name
    if inside.is_dir():
        return inside
    return pkg.parent / name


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
        data = yaml.safe_load(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError, RecursionError, yaml.YAMLError) as exc:
        # ValueError: e.g. a "\U7fffffff" escape (PyYAML calls chr() on it); RecursionError: absurd nesting.
        raise ConfigError(f"{p}: unreadable recipe: {type(exc).__name__}: {exc}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{p}: a recipe must be a mapping")
    return recipe_from_dict(data, where=str(p))


def recipe_from_dict(data: dict[str, Any], *, where: str = "recipe") -> Recipe:
    """Validate a recipe mapping, each stage section by its strict model, so that a bad recipe fails before
    any work starts. Errors name the file, the field and the value."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: a recipe must be a mapping, got {type(data).__name__}")
    version = data.get("recipe_version", RECIPE_VERSION)
    if version != RECIPE_VERSION or isinstance(version, bool):
        raise ConfigError(f"{where}: recipe_version {version!r} unsupported (expected {RECIPE_VERSION})")
    data = {k: v for k, v in data.items() if not (k in STAGE_SECTIONS and v is None)}
    return Recipe.from_dict(data, where=where)
