import os

os.environ.setdefault("MUJOCO_GL", "egl")

# One torch thread: where a few cores are shared, multi-threaded torch on small ops spends most of its
# time synchronising (evaluation tests ran many times slower under load). Results are unaffected.
import torch  # noqa: E402

torch.set_num_threads(1)
