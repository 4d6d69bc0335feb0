"""l2s-mj: a MuJoCo benchmark for exploring unknown 3D scenes with view utilities (Learn-to-Score)."""

import os

# The hot paths multiply many small matrices ([N, 3] @ [3, 3]) beside numba's own worker threads;
# OpenBLAS threads then only contend for the cores (measured: 6 ms -> 120 ms per 640x480 frame's
# rays on 2 cores). Parallelism comes from numba and torch instead. Takes effect when l2s_mj is
# imported before numpy (the CLI, the workers, the tests); an explicit setting wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
# Idle OpenMP workers sleep instead of spinning (on 2 shared cores spinning cost ~25 % of
# integration wall time, eval/bench_map.py).
os.environ.setdefault("OMP_WAIT_POLICY", "passive")

__version__ = "0.1.0"
