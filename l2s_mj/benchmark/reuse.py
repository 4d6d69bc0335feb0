"""Scoring added utilities against stored baselines (``l2s bench --add``): the stored episodes whose
job key still matches are reused, the others say why they no longer match and run again.

A results folder records what its keys were made of (``key_inputs``: the l2s_mj version, each
scene's ``scene.xml`` and start-manifest digests, the checkpoint's), so that a key that no longer
matches is explained by the input that moved; results written before this record fall back to
the settings of their config and a list of what else a key covers.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import l2s_mj
from l2s_mj.benchmark.config import DEFAULT_VARIANT, NUMBER_SETTINGS, BenchConfig, number_settings, settings_difference
from l2s_mj.benchmark.jobs import EpisodeJob, checkpoint_digest, manifest_digest, plan_jobs, scene_digest
from l2s_mj.errors import L2SError
from l2s_mj.utilities.learned import FLOAT32
from l2s_mj.utilities.plugins import resolve_utility
from l2s_mj.utilities.registry import LEARNED

RESULTS_FILE = "results.json"


def key_inputs(config: BenchConfig) -> dict:
    """What the config's job keys hash besides its settings (through the key's own digest functions)."""
    return {
        "version": l2s_mj.__version__,
        "scenes": {scene: {"scene_xml_sha256": scene_digest(scene), "start_manifest_sha256": manifest_digest(scene)}
                   for scene in config.scenes},
        "checkpoint_sha256": checkpoint_digest(config.checkpoint) if LEARNED in config.utilities else None,
    }


def read_baselines(path) -> dict:
    """A results folder's (or results.json file's) contents; an L2SError names a missing or corrupt one."""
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
    return data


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


def _why(job: EpisodeJob, config: BenchConfig, stored: dict, current_inputs: dict) -> str:
    """The input that moved between the stored run and this one, for ``job``."""
    stored_config = stored["config"]
    differences = settings_difference({key: stored_config[key] for key in NUMBER_SETTINGS
                                       if key != "checkpoint" and key in stored_config}, number_settings(config))
    if job.utility == LEARNED and stored_config.get("inference_dtype", FLOAT32) != config.inference_dtype:
        differences.append(f"inference_dtype {stored_config.get('inference_dtype', FLOAT32)!r} -> "
                           f"{config.inference_dtype!r} (--inference-dtype pins it)")
    if differences:
        return f"settings differ ({', '.join(differences)})"
    recorded = stored.get("key_inputs")
    if recorded is None:
        if stored.get("versions", {}).get("l2s_mj") != current_inputs["version"]:
            return f"l2s_mj {stored.get('versions', {}).get('l2s_mj')} -> {current_inputs['version']}"
        return ("the settings match, so another input of the key moved: the scene's scene.xml, its start manifest, "
                "the checkpoint, the ray reduction or a plugin's module (the stored results record no key inputs)")
    reasons = []
    if recorded.get("version") != current_inputs["version"]:
        reasons.append(f"l2s_mj {recorded.get('version')} -> {current_inputs['version']}")
    before, now = recorded.get("scenes", {}).get(job.scene, {}), current_inputs["scenes"][job.scene]
    for name, label in (("scene_xml_sha256", "scene.xml"), ("start_manifest_sha256", "start manifest")):
        if before.get(name) != now[name]:
            reasons.append(f"{label} {str(before.get(name))[:12]} -> {str(now[name])[:12]}")
    if job.utility == LEARNED and recorded.get("checkpoint_sha256") != current_inputs["checkpoint_sha256"]:
        reasons.append(f"checkpoint {str(recorded.get('checkpoint_sha256'))[:12]} -> "
                       f"{str(current_inputs['checkpoint_sha256'])[:12]}")
    return "; ".join(reasons) or "the utility's module or the ray reduction changed"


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
            stale.setdefault((job.scene, job.label, _why(job, config, stored, current)), []).append(job.start_index)
    lines = [f"{scene}/{label} starts {','.join(map(str, starts))}: key no longer matches: {why}"
             for (scene, label, why), starts in stale.items()]
    return reused, lines
