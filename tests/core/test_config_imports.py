"""Validating a spec loads no torch: the API validates every submitted spec and builds no network,
so the config layer (and its preset table) must stay plain data."""

from __future__ import annotations

import json
import subprocess
import sys

PROBE = """
import json, sys
import hjepa_core.configs
from hjepa_core.configs.experiment import ExperimentSpec
from hjepa_core.configs.sweep import SweepSpec
spec = ExperimentSpec(task="reach", model={"preset": "mini", "levels": 1})
SweepSpec(name="s", base=spec, grid={"model.preset": ["nano", "tiny"]}).expand()
print(json.dumps({"torch": sorted(m for m in sys.modules if m == "torch" or m.startswith("torch.")),
                  "latent_dims": list(spec.model.latent_dims)}))
"""


def test_validating_a_spec_does_not_import_torch():
    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, check=True)
    result = json.loads(out.stdout.splitlines()[-1])
    assert result["latent_dims"] == [128]  # the preset was applied, so the table was read
    assert result["torch"] == []
