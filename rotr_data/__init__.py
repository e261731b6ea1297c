"""rotr_data: raw driving logs and vector maps to leakage-free, rasterized behaviour-prediction datasets."""

__version__ = "0.6.0"
