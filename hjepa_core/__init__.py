"""hjepa_core: the science of hjepa-lab (envs, data, models, training, planning, evaluation,
scaling-law fit, configs). Usable alone from a notebook; imports no web, DB or Ray code."""

__version__ = "0.1.0"
