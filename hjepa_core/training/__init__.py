"""Training the H-JEPA: the train stage, checkpoints, EMA (Eq. 8), diagnostics and collapse detection.

    checkpoint = train(spec, dataset_dir, out_dir)     # out/ckpt-STEP.pt ..., out/final.pt
    model = load_model(checkpoint)                     # eval mode; model.metadata has the data's task etc.
"""

from hjepa_core.training.checkpoint import load_model, read_checkpoint, save_checkpoint
from hjepa_core.training.collapse import CollapseDetector, is_collapsed
from hjepa_core.training.ema import ema_momentum, ema_update
from hjepa_core.training.metrics import dimension_std, rankme, sensitivity
from hjepa_core.training.objective import compute_losses
from hjepa_core.training.trainer import Trainer, check_dataset, dataset_metadata, train

__all__ = [
    "CollapseDetector",
    "Trainer",
    "check_dataset",
    "compute_losses",
    "dataset_metadata",
    "dimension_std",
    "ema_momentum",
    "ema_update",
    "is_collapsed",
    "load_model",
    "rankme",
    "read_checkpoint",
    "save_checkpoint",
    "sensitivity",
    "train",
]
