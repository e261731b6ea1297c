"""Strict configuration models: the one pattern every rotr config follows.

A config is a pydantic v2 model deriving from :class:`StrictConfig`:

* ``strict=True``: no coercion. ``interpolate: 'no'`` is a string, not a bool, and is refused;
  ``radius_m: true`` is refused (a bool is not a number); ``seed: 'abc'`` is refused. An int is accepted
  for a float field (pydantic's strict mode allows that widening, and YAML writes ``50`` for ``50.0``).
* ``extra='forbid'``: an unknown (e.g. misspelt) key is an error listing the allowed ones.
* ``frozen=True``: configs are values (hashable, safe to share with worker processes).
* Any ``ValidationError`` becomes one :class:`rotr_data.errors.ConfigError` whose message names the
  dotted field (``events.radius_m``), the reason and the value that was given; the CLI prints it as one
  ``error:`` line. Cross-field checks go in a ``model_validator(mode="after")`` and raise
  :class:`ConfigError` themselves, naming the fields.

Sequences read from YAML arrive as lists; fields typed as tuples use :data:`StrTuple` /
:func:`seq_to_tuple`, which accept a list or tuple but never a bare string (so ``test_intersections:
"m/1"`` is an error, not the three ids ``m``, ``/``, ``1``).

Usage::

    class MyConfig(StrictConfig):
        section: ClassVar[str] = "my_stage"          # prefix of the field names in messages
        radius_m: PositiveFloat = 20.0
        mode: Literal["a", "b"] = "a"

    cfg = MyConfig.from_dict(yaml_section)          # or MyConfig(radius_m=5.0): same validation
    cfg.to_json()                                    # plain JSON-able dict, field order kept
"""

from __future__ import annotations

from typing import Annotated, Any, ClassVar

from pydantic import AfterValidator, BaseModel, BeforeValidator, ConfigDict, Field, ValidationError

from rotr_data.errors import ConfigError


def _short(value: Any, limit: int = 80) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 1] + "…"


def config_error(exc: ValidationError, section: str = "", *, where: str = "") -> ConfigError:
    """Turn a pydantic ``ValidationError`` into one :class:`ConfigError` naming each field and value.

    ``section`` prefixes field names (``events`` gives ``events.radius_m``); ``where`` (e.g. the recipe
    file) prefixes the whole message.
    """
    parts = []
    for err in exc.errors(include_url=False):
        loc = ".".join(str(x) for x in (section, *err["loc"]) if x != "")
        name = loc or section or "config"
        if err["type"] == "extra_forbidden":
            parts.append(f"{name}: unknown field (value {_short(err['input'])})")
        elif err["type"] == "missing":
            parts.append(f"{name}: missing required field")
        else:
            msg = err["msg"]
            if msg.startswith("Value error, "):
                msg = msg[len("Value error, "):]
            parts.append(f"{name}: {msg[:1].lower() + msg[1:]}, got {_short(err['input'])}")
    text = "; ".join(parts)
    return ConfigError(f"{where}: {text}" if where else text)


class StrictConfig(BaseModel):
    """Base of every rotr config model (see the module docstring)."""

    model_config = ConfigDict(strict=True, extra="forbid", frozen=True, allow_inf_nan=False,
                              validate_default=False)
    section: ClassVar[str] = ""
    """Prefix of field names in error messages (the recipe section, e.g. ``events``)."""

    def __init__(self, **data: Any) -> None:
        try:
            super().__init__(**data)
        except ValidationError as exc:
            raise config_error(exc, self.section) from None

    @classmethod
    def from_dict(cls, data: dict[str, Any] | None, *, where: str = ""):  # type: ignore[no-untyped-def]
        """Validate a mapping (a recipe section; ``None`` means all defaults)."""
        if data is None:
            data = {}
        if not isinstance(data, dict):
            msg = f"{cls.section or cls.__name__}: expected a mapping of fields, got {_short(data)}"
            raise ConfigError(f"{where}: {msg}" if where else msg)
        if any(not isinstance(k, str) for k in data):
            bad = next(k for k in data if not isinstance(k, str))
            raise ConfigError(f"{cls.section or cls.__name__}: field names must be strings, got {_short(bad)}")
        try:
            # A subclass with a custom __init__ (this base has one) is validated through it, so the
            # ValidationError usually arrives here already turned into a ConfigError.
            return cls.model_validate(data)
        except ValidationError as exc:
            raise config_error(exc, cls.section, where=where) from None
        except ConfigError as exc:
            if not where:
                raise
            raise ConfigError(f"{where}: {exc}") from None

    def to_json(self) -> dict[str, Any]:
        """Plain JSON-able dict (tuples as lists), in field order."""
        return self.model_dump(mode="json")


def seq_to_tuple(value: Any) -> Any:
    """Accept a list or tuple for a tuple field (YAML has no tuples); anything else is left for the strict
    tuple check to refuse, including a bare string."""
    return tuple(value) if isinstance(value, list) else value


def _no_duplicates(value: tuple[str, ...]) -> tuple[str, ...]:
    if len(set(value)) != len(value):
        dup = sorted({v for v in value if value.count(v) > 1})
        raise ValueError(f"repeats {dup}")
    return value


StrTuple = Annotated[tuple[str, ...], BeforeValidator(seq_to_tuple), AfterValidator(_no_duplicates)]
"""A tuple of distinct strings, given in YAML as a list."""
PositiveFloat = Annotated[float, Field(gt=0)]
NonNegativeFloat = Annotated[float, Field(ge=0)]
PositiveInt = Annotated[int, Field(gt=0)]

__all__ = ["NonNegativeFloat", "PositiveFloat", "PositiveInt", "StrTuple", "StrictConfig", "config_error",
           "seq_to_tuple"]
