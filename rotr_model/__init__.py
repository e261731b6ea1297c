"""rotr_model: the models, baselines and metrics of "Rules of the Road" (Hong, Sapp, Philbin, CVPR 2019)."""

from rotr_data import __version__  # one version for the whole distribution (pyproject reads rotr_data's)

__all__ = ["__version__"]
