"""What an observation is, by default: one source for the env, the data, the model and `hjepa models`.

The default experiment observes state (the CPU recipe: `hjepa_core.configs.data`), so a bare `EnvConfig`,
`DataConfig` or `ModelConfig` observes state too, and `hjepa models` counts P for it. Pixels are the
paper scale's, asked for explicitly; their frames are Table VII's 64x64 by default.
"""

from __future__ import annotations

from typing import Literal

ObsMode = Literal["pixels", "state"]

DEFAULT_OBS_MODE: ObsMode = "state"
DEFAULT_IMAGE_SIZE = 64  # Table VII: square RGB frames of this side, in pixels
