"""The paper's networks: encoder + decoder + head, configured by ``ModelConfig``."""

from rotr_model.models.model import ModelConfig, RotrModel, build_model

__all__ = ["ModelConfig", "RotrModel", "build_model"]
