import os

os.environ.setdefault("MUJOCO_GL", "egl")

# One torch thread: on a shared 2-core machine two-thread torch on small ops spends most of its
# time synchronising (measured 10x slower evaluation tests under load). Results are unaffected.
import torch  # noqa: E402

torch.set_num_threads(1)
