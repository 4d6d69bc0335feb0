"""The episode defaults the CLI shows and uses, read from ``EpisodeConfig`` and ``CameraSpec``."""

from __future__ import annotations

import dataclasses

from l2s_mj.episode import EpisodeConfig
from l2s_mj.geometry import CameraSpec


def episode_defaults() -> dict:
    """``EpisodeConfig``'s default values by field name, the camera's fields (width, height,
    hfov_deg) among them."""
    values = {f.name: f.default for f in dataclasses.fields(EpisodeConfig) if f.default is not dataclasses.MISSING}
    values.update(dataclasses.asdict(CameraSpec()))
    return values
