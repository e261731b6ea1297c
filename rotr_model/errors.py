"""Errors of rotr_model. A ``UserError`` is a user mistake: the CLI prints one line and exits with status 2."""

from __future__ import annotations


class UserError(Exception):
    """Bad path, bad option, incompatible dataset / checkpoint: reported as one ``error:`` line, exit 2."""


class ModelConfigError(UserError, ValueError):
    """A model configuration that cannot work with the dataset (e.g. temporal kernels vs history frames)."""
