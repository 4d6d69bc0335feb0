"""Every committed result whose numbers come from episodes, regenerated in one recorded command.

    python eval/regenerate.py --list                     # the entries, their commands and outputs (JSON)
    python eval/regenerate.py [--only NAME ...] [--work build/regenerate] [--workers 2]

A change that moves numbers (a new default checkpoint, a new render, new job keys) is followed by
one regeneration of everything below, in this order, so that derived tables read fresh runs. A
benchmark run goes into ``--work/NAME`` (resumable: a rerun reuses every finished episode by key)
and, once it finished, its report, results and plots replace the committed ones of the same names
in ``eval/results/NAME``; a script writes its own ``eval/results`` file. Finished entries are
recorded in ``--work/done.json`` with the commit that made them, so a rerun after a kill, or in the
next session on the same commit, skips them. Each finished entry is also written into
``eval/results/regenerated.json`` (command, commit, CPU, seconds), the record that every committed
result of this round came from one code version. An entry that needs what this machine lacks
(bfloat16 for ``beyond_bf16``) is skipped with a line saying so.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import NamedTuple

from l2s_mj.executor import cpu_model
from l2s_mj.io import atomic_write_text
from l2s_mj.utilities.learned import cpu_supports_bfloat16

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "eval" / "results"
RECORD = RESULTS / "regenerated.json"
BENCH_FILES = ("report.md", "results.json", "*.png")


class Entry(NamedTuple):
    """One committed result: a bench config (``config``) or a script command (``argv``, where
    ``{work}`` stands for the work folder); ``stdout`` names the file a script's output goes to."""

    name: str
    config: str | None = None
    argv: tuple = ()
    bench_options: tuple = ()
    stdout: str | None = None
    needs_bfloat16: bool = False

    def bfloat16_only(self) -> "Entry":
        return self._replace(needs_bfloat16=True)

    def command(self, work: Path, workers: int) -> list[str]:
        if self.config:
            return ["l2s", "bench", "--config", self.config, "--out", str(work / self.name),
                    "--workers", str(workers), *self.bench_options]
        return ["python", *(part.replace("{work}", str(work)) for part in self.argv)]


def _script(name: str, *argv: str, stdout: str | None = None) -> Entry:
    return Entry(name, argv=("eval/" + argv[0], *argv[1:]), stdout=stdout)


ENTRIES = (
    Entry("quick", "quick"),
    Entry("medium", "medium"),
    Entry("catalogue", "catalogue"),
    Entry("terrain", "terrain"),
    Entry("catalogue_100", "catalogue", bench_options=("--steps", "100")),  # issue 25's targets are read at 100 steps
    Entry("terrain_100", "terrain", bench_options=("--steps", "100")),
    Entry("dynamics_static", "dynamics_static"),
    Entry("dynamics_actors", "dynamics_actors"),
    Entry("dynamics_masked", "dynamics_masked"),
    Entry("dynamics_crowd_actors", "dynamics_crowd_actors"),
    Entry("dynamics_crowd_masked", "dynamics_crowd_masked"),
    Entry("beyond", "beyond"),
    Entry("beyond_bf16", "beyond", bench_options=("--inference-dtype", "bfloat16"), needs_bfloat16=True),
    _script("dynamics", "dynamics_table.py", "--results", "{work}", "--out", "eval/results/dynamics.json"),
    _script("dynamics_crowd", "dynamics_table.py", "--results", "{work}", "--on", "dynamics_crowd_actors",
            "--masked", "dynamics_crowd_masked", "--out", "eval/results/dynamics_crowd.json"),
    _script("protocol_check", "protocol_check.py", "--out", "eval/results/protocol_check.json"),
    _script("beyond_vs_bf16", "compare_runs.py", "eval/results/beyond/results.json",
            "eval/results/beyond_bf16/results.json", "--out", "eval/results/beyond_vs_bf16.json").bfloat16_only(),
    _script("oracle_bound_lookahead", "oracle_bound_lookahead.py", "--out", "eval/results/oracle_bound_lookahead.json"),
    _script("start_admissibility", "start_admissibility.py", "--out", "eval/results/start_admissibility.json"),
    _script("travel_lambda_sweep", "travel_lambda_sweep.py", "--workers", "2", "--out", "{work}/travel_lambda_sweep",
            "--scenes-dir", "{work}/dev_scenes", stdout="eval/results/travel_lambda_sweep.json"),
    _script("campaign_eval", "campaign_eval.py", "--checkpoints", "learned.pt", "cities_finetuned.pt",
            "campaigns/scorenet/best.pt", "--campaign", "campaigns/scorenet.toml", "--workers", "2",
            "--out", "{work}/campaign_eval", "--json", "eval/results/campaign_eval.json"),
    _script("readme_table", "update_readme.py", "eval/results/quick/results.json"),
    _script("refactor_guard", "refactor_guard.py", "--write"),
)


def commit() -> str:
    """The code version the numbers come from: the last commit that changed ``l2s_mj`` (``+dirty`` with
    uncommitted changes there), so that commits of results or docs between entries keep it."""
    done = subprocess.run(["git", "-C", str(ROOT), "log", "-1", "--format=%h", "--", "l2s_mj"], capture_output=True,
                          text=True)
    dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no", "l2s_mj"],
                           capture_output=True, text=True).stdout.strip()
    return done.stdout.strip() + ("+dirty" if dirty else "")


def _load(path: Path) -> dict:
    return json.loads(path.read_text()) if path.is_file() else {}


def _publish(run: Path, name: str) -> list[str]:
    """Copy a finished bench run's report, results and plots into ``eval/results/NAME``."""
    target = RESULTS / name
    target.mkdir(parents=True, exist_ok=True)
    copied = []
    for pattern in BENCH_FILES:
        for path in sorted(run.glob(pattern)):
            shutil.copy2(path, target / path.name)
            copied.append(str((target / path.name).relative_to(ROOT)))
    return copied


def run_entry(entry: Entry, work: Path, workers: int) -> dict:
    argv = entry.command(work, workers)
    executable = [sys.executable, "-m", "l2s_mj", *argv[1:]] if argv[0] == "l2s" else [sys.executable, *argv[1:]]
    started = time.perf_counter()
    done = subprocess.run(executable, cwd=ROOT, capture_output=bool(entry.stdout), text=True)
    if done.returncode:
        raise SystemExit(f"regenerate: {entry.name} failed (exit {done.returncode}): {' '.join(argv)}")
    if entry.stdout:
        atomic_write_text(ROOT / entry.stdout, done.stdout)
    outputs = _publish(ROOT / work / entry.name, entry.name) if entry.config else []
    return {"command": " ".join(argv), "seconds": round(time.perf_counter() - started, 1), "outputs": outputs,
            "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--list", action="store_true", help="print the entries and stop")
    parser.add_argument("--only", nargs="+", default=None, metavar="NAME")
    parser.add_argument("--work", default="build/regenerate", help="run folders (relative to the repository root)")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args(argv)
    work = Path(args.work)  # commands run in the repository root and name it as given
    known = {entry.name: entry for entry in ENTRIES}
    unknown = sorted(set(args.only or ()) - set(known))
    if unknown:
        print(f"regenerate: unknown entries {', '.join(unknown)} (known: {', '.join(known)})", file=sys.stderr)
        return 2
    if args.list:
        print(json.dumps([{"name": e.name, "command": " ".join(e.command(work, args.workers))} for e in ENTRIES], indent=1))
        return 0
    (ROOT / work).mkdir(parents=True, exist_ok=True)
    version = commit()
    done_path = ROOT / work / "done.json"
    done = _load(done_path)
    record = _load(RECORD) if _load(RECORD).get("commit") == version else {"commit": version, "entries": {}}
    record["cpu"] = cpu_model()
    for entry in ENTRIES:
        if args.only and entry.name not in args.only:
            continue
        if done.get(entry.name) == version:
            print(f"regenerate: {entry.name} already regenerated at {version}", file=sys.stderr)
            continue
        if entry.needs_bfloat16 and not cpu_supports_bfloat16():
            print(f"regenerate: {entry.name} skipped: this CPU has no native bfloat16", file=sys.stderr)
            continue
        print(f"regenerate: {entry.name}: {' '.join(entry.command(work, args.workers))}", file=sys.stderr)
        record["entries"][entry.name] = run_entry(entry, work, args.workers)
        done[entry.name] = version
        atomic_write_text(done_path, json.dumps(done, indent=1) + "\n")
        atomic_write_text(RECORD, json.dumps(record, indent=1, sort_keys=True) + "\n")
    print(json.dumps(record, indent=1, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
