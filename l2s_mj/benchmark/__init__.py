"""The benchmark: scenes x utilities x episodes (+ noise cases), aggregated into the paper's tables.

``config`` parses and validates a TOML config, ``jobs`` lays out the episodes and their folders,
``runner`` runs them (process pool or Ray, resumable), ``heldout`` generates Table 1's held-out
datasets with the learning room's datagen, ``aggregate`` computes the tables,
``report`` writes results.json, report.md and the plots.
"""

from l2s_mj.benchmark.config import BenchConfig, load_config
from l2s_mj.benchmark.runner import run_benchmark

__all__ = ["BenchConfig", "load_config", "run_benchmark"]
