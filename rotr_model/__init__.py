"""rotr_model: the models, baselines and metrics of "Rules of the Road" (Hong, Sapp, Philbin, CVPR 2019)."""

__version__ = "0.1.0"
