import os

import l2s_mj  # noqa: F401  (sets the BLAS thread default before numpy loads)

os.environ.setdefault("MUJOCO_GL", "egl")
