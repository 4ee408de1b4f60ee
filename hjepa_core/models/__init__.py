"""The H-JEPA world model (paper §III-B, §IV-D): encoders, predictors, their composition, parameter
counts. The preset size table is plain data and lives in `hjepa_core.configs.presets`."""

from hjepa_core.models.hjepa import HJEPA
from hjepa_core.models.params import count_parameters, parameter_count

__all__ = ["HJEPA", "count_parameters", "parameter_count"]
