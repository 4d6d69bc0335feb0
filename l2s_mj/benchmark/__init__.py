"""The benchmark: scenes x utilities x episodes (+ noise cases), aggregated into the paper's tables.

``config`` parses and validates a TOML config (overrides of ``EpisodeConfig``), ``jobs`` lays out
the episodes, their folders and keys (``digests``: what a key holds beside the settings),
``runner`` runs the stages: plan, episodes (process pool or Ray, resumable), Table 1 (``heldout``:
held-out datasets by the learning room's datagen and the checkpoint's evaluation) and the report
(``aggregate`` computes the tables, ``report`` renders results.json, report.md and the plots).
"""

from l2s_mj.benchmark.config import BenchConfig, load_config
from l2s_mj.benchmark.runner import run_benchmark

__all__ = ["BenchConfig", "load_config", "run_benchmark"]
