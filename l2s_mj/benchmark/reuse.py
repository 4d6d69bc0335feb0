"""Scoring added utilities against stored baselines (``l2s bench --add``): the stored episodes whose
job key still matches are reused, the others say why they no longer match and run again.

A results folder records what its keys were made of (``jobs.key_inputs``: the key version, the
l2s_mj version, each scene's ``scene.xml`` and start-manifest digests and voxel size, the
checkpoint's), so that a key that no longer matches is explained by the input that moved. A run
made with another key version (results written before the version was recorded are version 1)
shares no key with this one: it is refused whole, naming the command that makes new baselines.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from l2s_mj.benchmark.config import DEFAULT_VARIANT, JOB_FIELDS, BenchConfig, settings_difference
from l2s_mj.benchmark.digests import KEY_VERSION, utility_provenance
from l2s_mj.benchmark.jobs import EpisodeJob, key_inputs, plan_jobs
from l2s_mj.errors import L2SError
from l2s_mj.utilities.plugins import resolve_utility
from l2s_mj.utilities.registry import UTILITIES

RESULTS_FILE = "results.json"
FIRST_KEY_VERSION = 1  # the key version of results that record none


def read_baselines(path) -> dict:
    """A results folder's (or results.json file's) contents; an L2SError names a missing or corrupt
    one, or one made with another key version."""
    path = Path(path)
    file = path / RESULTS_FILE if path.is_dir() else path
    try:
        data = json.loads(file.read_text())
    except FileNotFoundError:
        raise L2SError(f"bench --add: no stored results at {file} (give their folder with --baselines)") from None
    except (OSError, ValueError) as error:
        raise L2SError(f"bench --add: {file}: not readable results ({error})") from None
    if not isinstance(data, dict) or not isinstance(data.get("episodes"), list) or "config" not in data:
        raise L2SError(f"bench --add: {file}: not the results.json of a benchmark run")
    version = stored_key_version(data)
    if version != KEY_VERSION:
        name = data["config"].get("name", "NAME")
        raise L2SError(f"bench --add: {file} was made with job key version {version} and this l2s_mj makes version "
                       f"{KEY_VERSION}, so none of its episodes can be reused; make new baselines with "
                       f"`l2s bench --config {name} --out DIR` and pass --baselines DIR")
    return data


def stored_key_version(stored: dict) -> int:
    """The job key version a stored run was made with."""
    return stored.get("key_inputs", {}).get("key_version", FIRST_KEY_VERSION)


def with_added(config: BenchConfig, added: list[str], stored: dict) -> BenchConfig:
    """``config`` with the added utilities after its own; they must be new to it and to the stored run."""
    if stored["config"].get("name") != config.name:
        raise L2SError(f"bench --add: the stored results are of config {stored['config'].get('name')!r}, "
                       f"not {config.name!r}")
    for utility in added:
        if utility in config.utilities or utility in stored["config"].get("utilities", []):
            raise L2SError(f"bench --add: utility {utility!r} is already in config {config.name!r}")
        resolve_utility(utility)
    return dataclasses.replace(config, utilities=(*config.utilities, *added))


def _identity(result: dict) -> tuple:
    return result["scene"], result["utility"], result["start_index"], result["noise"], result.get("variant", DEFAULT_VARIANT)


def _why(job: EpisodeJob, config: BenchConfig, stored: dict, result: dict, current: dict) -> str:
    """The input that moved between the stored run and this one, for ``job`` (``result``: its stored one)."""
    settings = {key: value for key, value in job.episode_config(config).number_settings().items()
                if key not in (*JOB_FIELDS, "checkpoint")}
    before = stored["config"].get("episode", {})
    differences = settings_difference({key: before.get(key) for key in settings}, settings)
    if differences:
        return f"settings differ ({', '.join(differences)})"
    recorded, reasons = stored["key_inputs"], []
    if recorded.get("version") != current["version"]:
        reasons.append(f"l2s_mj {recorded.get('version')} -> {current['version']}")
    scene_before, scene_now = recorded.get("scenes", {}).get(job.scene, {}), current["scenes"][job.scene]
    for name, label in (("scene_xml_sha256", "scene.xml"), ("start_manifest_sha256", "start manifest"),
                        ("voxel_size", "voxel size")):
        if scene_before.get(name) != scene_now[name]:
            reasons.append(f"{label} {str(scene_before.get(name))[:12]} -> {str(scene_now[name])[:12]}")
    if "checkpoint" in job.episode_config(config).number_settings() and \
            recorded.get("checkpoint_sha256") != current["checkpoint_sha256"]:
        reasons.append(f"checkpoint {str(recorded.get('checkpoint_sha256'))[:12]} -> "
                       f"{str(current['checkpoint_sha256'])[:12]}")
    if job.utility not in UTILITIES:  # a plugin's key holds its module's digest
        module_before = result.get("utility_provenance", {}).get("module_sha256")
        module_now = utility_provenance(job.utility)["module_sha256"]
        if module_before != module_now:
            reasons.append(f"plugin module {str(module_before)[:12]} -> {str(module_now)[:12]}")
    return "; ".join(reasons) or "no recorded input of the key moved"


def reusable(config: BenchConfig, stored: dict) -> tuple[dict, list[str]]:
    """The stored results of ``config``'s jobs whose key still matches ({job: result}) and one line per
    scene and utility whose stored episodes no longer match, saying why (those jobs run again)."""
    by_identity = {_identity(result): result for result in stored["episodes"] if "failed" not in result}
    current = key_inputs(config)
    reused, stale = {}, {}
    for job in plan_jobs(config):
        result = by_identity.get((job.scene, job.utility, job.start_index, job.noise, job.variant))
        if result is None:
            continue
        if result.get("key") == job.key(config):
            reused[job] = result
        else:
            stale.setdefault((job.scene, job.label, _why(job, config, stored, result, current)), []).append(
                job.start_index)
    lines = [f"{scene}/{label} starts {','.join(map(str, starts))}: key no longer matches: {why}"
             for (scene, label, why), starts in stale.items()]
    return reused, lines
