"""A bench config dict written as TOML: the top-level keys, then its ``[episode]`` table (nested
tables such as the camera inline)."""

import json


def _value(value) -> str:
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, dict):
        return "{" + ", ".join(f"{key} = {_value(item)}" for key, item in value.items()) + "}"
    return json.dumps(value)


def config_toml(config: dict) -> str:
    lines = [f"{key} = {_value(value)}" for key, value in config.items() if key != "episode"]
    if "episode" in config:
        lines += ["", "[episode]", *(f"{key} = {_value(value)}" for key, value in config["episode"].items())]
    return "\n".join(lines) + "\n"
