"""The H-JEPA world model (paper §III-B, §IV-D): encoders, predictors, their composition, presets."""

from hjepa_core.models.hjepa import HJEPA
from hjepa_core.models.params import count_parameters, parameter_count
from hjepa_core.models.presets import CPU_PRESETS, PAPER_PRESETS, PAPER_TOLERANCE, PRESETS, Preset

__all__ = [
    "CPU_PRESETS",
    "HJEPA",
    "PAPER_PRESETS",
    "PAPER_TOLERANCE",
    "PRESETS",
    "Preset",
    "count_parameters",
    "parameter_count",
]
