"""Check (or rewrite, with --write) the committed README.md and recipe.json of every catalogue
scene against a fresh build of it; prints one JSON object.

The suite checks the cheap procedural scenes (tests/test_scenes_readmes.py) and the OSM scenes'
hull counts (tests/test_scenes_osm.py); whole builds of every scene are checked here.

Usage: python eval/check_scene_readmes.py [--scenes NAME ...] [--write]
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

from l2s_mj.scenes import SCENE_NAMES, SCENES_ROOT, build_scene

COMMITTED = ("README.md", "recipe.json")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", nargs="+", default=list(SCENE_NAMES), choices=SCENE_NAMES)
    parser.add_argument("--write", action="store_true", help="copy the built files over the committed ones")
    args = parser.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory(prefix="check_readmes_") as tmp:
        for name in args.scenes:
            started = time.perf_counter()
            built = build_scene(name, Path(tmp) / name, cache_dir=SCENES_ROOT / ".cache" / "hulls")
            same = {file: (built / file).read_text() == (SCENES_ROOT / name / file).read_text()
                    if (SCENES_ROOT / name / file).is_file() else False for file in COMMITTED}
            if args.write:
                for file in COMMITTED:
                    shutil.copyfile(built / file, SCENES_ROOT / name / file)
            rows.append({"scene": name, "matches": all(same.values()), "files": same,
                         "build_s": round(time.perf_counter() - started, 1)})
            print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    print(json.dumps({"check": "scene_readmes", "written": args.write, "scenes": rows}, indent=1))
    return 0 if args.write or all(row["matches"] for row in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
