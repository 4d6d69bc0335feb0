"""The paper's 3D ConvNet (``ScoreNet``) and its checkpoint format.

Input: [B, C, D, H, W] = [B, 6, 8, 16, 16] (channels first; D is the vertical axis of the
camera-aligned grid). ``NetConfig.blocks`` blocks of ``units`` units (Conv3d 3x3x3 pad 1 ->
BatchNorm3d -> ReLU), each conv adding ``features`` channels, MaxPool3d /2 after each block, then
FC ``hidden[0]`` -> ReLU -> dropout -> FC ``hidden[1]`` -> ReLU -> dropout -> linear 1. He init.

A checkpoint holds the weights and a ``CheckpointMeta``: network config, target normalisation,
input layout (scales, grid, voxel size, channel order), dataset manifest hash and code version.
This module imports only torch, numpy, the standard library, ``l2s_mj.errors``, ``l2s_mj.io``
(atomic writes) and the mapping room's ``MultiScaleConfig`` (the input it reads, whose shape is
the default ``NetConfig``).
"""

from __future__ import annotations

import copy
import io
import pickle
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from l2s_mj.errors import L2SError
from l2s_mj.io import atomic_write_bytes
from l2s_mj.mapping.multiscale import MultiScaleConfig

CHECKPOINT_FORMAT = "l2s-scorenet"
CHECKPOINT_VERSION = 1
MAX_PARAMETERS = 50_000_000  # the paper's network has about 1 M; a checkpoint above this is refused
MAX_GRID_SIDE = 256
DEFAULT_INPUT_SHAPE = MultiScaleConfig().input_shape


@dataclass(frozen=True)
class NetConfig:
    """Sizes of the ConvNet; the defaults are the paper's best model."""

    in_channels: int = DEFAULT_INPUT_SHAPE[0]
    grid: tuple[int, int, int] = DEFAULT_INPUT_SHAPE[1:]
    blocks: int = 2
    units: int = 4
    features: int = 8
    hidden: tuple[int, ...] = (128, 32)
    dropout: float = 0.5

    def __post_init__(self):
        object.__setattr__(self, "grid", tuple(int(g) for g in self.grid))
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        if len(self.grid) != 3 or min(self.grid) <= 0:
            raise L2SError(f"net config: grid must be 3 positive sizes (D, H, W), got {self.grid}")
        if self.in_channels <= 0 or self.blocks < 0 or self.units <= 0 or self.features <= 0:
            raise L2SError(
                f"net config: in_channels, units and features must be positive and blocks >= 0, got "
                f"{self.in_channels}, {self.units}, {self.features}, {self.blocks}"
            )
        factor = 2**self.blocks
        if any(g % factor for g in self.grid):
            raise L2SError(f"net config: grid {self.grid} is not divisible by 2^{self.blocks}")
        if any(h <= 0 for h in self.hidden) or not 0.0 <= self.dropout < 1.0:
            raise L2SError(f"net config: hidden sizes {self.hidden} / dropout {self.dropout} invalid")

    @property
    def input_shape(self) -> tuple[int, int, int, int]:
        return (self.in_channels, *self.grid)

    @property
    def conv_channels(self) -> int:
        return self.in_channels + self.blocks * self.units * self.features

    @property
    def flat_size(self) -> int:
        factor = 2**self.blocks
        return self.conv_channels * int(np.prod([g // factor for g in self.grid]))

    def parameter_count(self) -> int:
        """Number of weights of the network of this config, computed without building it."""
        count, channels = 0, self.in_channels
        for _ in range(self.blocks * self.units):
            out = channels + self.features
            count += channels * out * 27 + 2 * out
            channels = out
        width = self.flat_size
        for hidden in (*self.hidden, 1):
            count += width * hidden + hidden
            width = hidden
        return count

    def to_dict(self) -> dict:
        data = asdict(self)
        data["grid"] = list(self.grid)
        data["hidden"] = list(self.hidden)
        return data

    @classmethod
    def from_dict(cls, data: dict) -> "NetConfig":
        try:
            return cls(**data)
        except TypeError as error:
            raise L2SError(f"net config: unexpected fields ({error})") from None


class ScoreNet(nn.Module):
    """Predicts a (normalised) view utility score from the multi-scale input: [B, C, D, H, W] -> [B]."""

    def __init__(self, config: NetConfig = NetConfig()):
        super().__init__()
        self.config = config
        layers: list[nn.Module] = []
        channels = config.in_channels
        for _ in range(config.blocks):
            for _ in range(config.units):
                out = channels + config.features
                layers += [
                    nn.Conv3d(channels, out, kernel_size=3, padding=1, bias=False),
                    nn.BatchNorm3d(out),
                    nn.ReLU(inplace=True),
                ]
                channels = out
            layers.append(nn.MaxPool3d(2))
        self.features = nn.Sequential(*layers)
        head: list[nn.Module] = []
        width = config.flat_size
        for hidden in config.hidden:
            head += [nn.Linear(width, hidden), nn.ReLU(inplace=True), nn.Dropout(config.dropout)]
            width = hidden
        head.append(nn.Linear(width, 1))
        self.head = nn.Sequential(*head)
        self.reset_parameters()
        self.to(memory_format=torch.channels_last_3d)

    def reset_parameters(self) -> None:
        """He (Glorot corrected for ReLU) initialisation; zero biases, unit BatchNorm."""
        for module in self.modules():
            if isinstance(module, (nn.Conv3d, nn.Linear)):
                nn.init.kaiming_normal_(module.weight, nonlinearity="relu")
                if module.bias is not None:
                    nn.init.zeros_(module.bias)
            elif isinstance(module, nn.BatchNorm3d):
                nn.init.ones_(module.weight)
                nn.init.zeros_(module.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.dim() != 5 or tuple(x.shape[1:]) != self.config.input_shape:
            raise L2SError(
                f"score net: expected input [B, {', '.join(map(str, self.config.input_shape))}], "
                f"got {list(x.shape)}"
            )
        features = self.features(x.contiguous(memory_format=torch.channels_last_3d))
        return self.head(torch.flatten(features, 1)).squeeze(1)

    def parameter_count(self) -> int:
        return sum(p.numel() for p in self.parameters())

    @torch.no_grad()
    def folded(self) -> "ScoreNet":
        """An inference copy (eval mode) with each BatchNorm folded into the conv before it.

        Same outputs as ``self.eval()`` up to float rounding, about 10-15 % faster on CPU; its
        state dict differs, so save the unfolded model.
        """
        model = copy.deepcopy(self).eval()
        layers = list(model.features)
        for index, layer in enumerate(layers[:-1]):
            norm = layers[index + 1]
            if isinstance(layer, nn.Conv3d) and isinstance(norm, nn.BatchNorm3d):
                scale = norm.weight / torch.sqrt(norm.running_var + norm.eps)
                conv = nn.Conv3d(layer.in_channels, layer.out_channels, layer.kernel_size,
                                 padding=layer.padding, bias=True).to(layer.weight.device)
                conv.weight.copy_(layer.weight * scale.view(-1, 1, 1, 1, 1))
                bias = layer.bias if layer.bias is not None else torch.zeros_like(norm.running_mean)
                conv.bias.copy_(norm.bias + (bias - norm.running_mean) * scale)
                layers[index], layers[index + 1] = conv, nn.Identity()
        model.features = nn.Sequential(*layers).to(memory_format=torch.channels_last_3d)
        return model.eval()


@dataclass
class CheckpointMeta:
    """Everything besides the weights that a checkpoint carries."""

    net: NetConfig = field(default_factory=NetConfig)
    target_mean: float = 0.0
    target_std: float = 1.0
    input_layout: dict = field(default_factory=dict)
    manifest_hash: str = ""
    code_version: str = ""
    extra: dict = field(default_factory=dict)

    def normalise(self, targets):
        return (targets - self.target_mean) / self.target_std

    def denormalise(self, predictions):
        """Network outputs -> oracle-score units."""
        return predictions * self.target_std + self.target_mean

    def to_dict(self) -> dict:
        return {
            "net": self.net.to_dict(),
            "target_mean": float(self.target_mean),
            "target_std": float(self.target_std),
            "input_layout": dict(self.input_layout),
            "manifest_hash": str(self.manifest_hash),
            "code_version": str(self.code_version),
            "extra": dict(self.extra),
        }

    @classmethod
    def from_dict(cls, data: dict) -> "CheckpointMeta":
        return cls(
            net=NetConfig.from_dict(data["net"]),
            target_mean=float(data["target_mean"]),
            target_std=float(data["target_std"]),
            input_layout=dict(data.get("input_layout", {})),
            manifest_hash=str(data.get("manifest_hash", "")),
            code_version=str(data.get("code_version", "")),
            extra=dict(data.get("extra", {})),
        )


def save_checkpoint(path, model: ScoreNet, meta: CheckpointMeta) -> None:
    """Write weights and meta to ``path`` atomically (temp file + rename)."""
    if meta.net != model.config:
        raise L2SError(f"checkpoint {path}: meta net config {meta.net} differs from the model's")
    state = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    buffer = io.BytesIO()
    torch.save(
        {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, "meta": meta.to_dict(), "state_dict": state},
        buffer,
    )
    atomic_write_bytes(path, buffer.getvalue())


def load_tagged(path: Path, expected_format: str, label: str, what: str, hint: str = "") -> dict:
    """A torch file written with ``{"format": expected_format, ...}``: unreadable, truncated or of
    another format -> one L2SError line starting with ``label`` (``hint`` ends it)."""
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as error:
        if "Weights only load failed" in str(error):
            raise L2SError(f"{label}: refused, it holds Python objects besides tensors (loading it could run "
                           f"code; not loaded){hint}") from None
        raise L2SError(f"{label}: truncated or not a torch file ({type(error).__name__}){hint}") from None
    except Exception as error:
        raise L2SError(f"{label}: unreadable or truncated ({type(error).__name__}){hint}") from None
    if not isinstance(payload, dict) or payload.get("format") != expected_format:
        raise L2SError(f"{label}: not {what}{hint}")
    return payload


def load_checkpoint(path, device="cpu") -> tuple[ScoreNet, CheckpointMeta]:
    """Load a checkpoint into a ``ScoreNet`` in eval mode on ``device``.

    A missing, truncated or foreign file, or weights of another architecture -> L2SError.
    """
    path = Path(path)
    if not path.is_file():
        raise L2SError(f"checkpoint {path}: no such file")
    payload = load_tagged(path, CHECKPOINT_FORMAT, f"checkpoint {path}", "an l2s ScoreNet checkpoint")
    if payload.get("version") != CHECKPOINT_VERSION:
        raise L2SError(f"checkpoint {path}: format version {payload.get('version')}, expected {CHECKPOINT_VERSION}")
    try:
        meta = CheckpointMeta.from_dict(payload["meta"])
    except (KeyError, TypeError, ValueError, OverflowError) as error:
        raise L2SError(f"checkpoint {path}: malformed meta ({error})") from None
    _check_checkpoint_values(path, meta, payload.get("state_dict"))
    model = ScoreNet(meta.net)
    try:
        model.load_state_dict(payload["state_dict"], strict=True)
    except (RuntimeError, KeyError) as error:
        first = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise L2SError(f"checkpoint {path}: weights do not match the ScoreNet architecture ({first})") from None
    return model.to(device).eval(), meta


def _check_checkpoint_values(path: Path, meta: CheckpointMeta, state) -> None:
    """Sizes bounded and every number finite, before the network is allocated."""
    net = meta.net
    if max(net.grid) > MAX_GRID_SIDE or net.in_channels > 1024 or net.features > 1024 or net.blocks * net.units > 64:
        raise L2SError(f"checkpoint {path}: network sizes out of range ({net})")
    parameters = net.parameter_count()
    if parameters > MAX_PARAMETERS:
        raise L2SError(f"checkpoint {path}: its network has {parameters} weights, more than the limit "
                       f"{MAX_PARAMETERS} (hidden {list(net.hidden)})")
    if not np.isfinite(meta.target_mean) or not np.isfinite(meta.target_std) or not meta.target_std > 0:
        raise L2SError(f"checkpoint {path}: target normalisation must be finite with std > 0, got mean "
                       f"{meta.target_mean}, std {meta.target_std}")
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise L2SError(f"checkpoint {path}: no state dict of tensors")
    for name, tensor in state.items():
        if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
            raise L2SError(f"checkpoint {path}: weights {name} are not all finite")


def channel_names(scales: int) -> list[str]:
    """The input's channel order: occupancy and uncertainty per scale, finest first."""
    return [f"{kind}_l{level}" for level in range(1, scales + 1) for kind in ("occupancy", "uncertainty")]


def make_input_layout(scales: int, grid, voxel_size: float, channels=None, **extra) -> dict:
    """The input layout dict stored in checkpoints and compared by ``check_input_layout``.

    ``grid`` is the (D, H, W) cells per scale in the network's order (D vertical); ``voxel_size`` the
    map's voxel size r (m); ``channels`` defaults to ``channel_names(scales)``; ``extra`` adds
    further fields that must match (plain numbers, strings or lists).
    """
    return {
        "scales": int(scales),
        "grid": [int(g) for g in grid],
        "voxel_size": float(voxel_size),
        "channels": list(channels) if channels is not None else channel_names(int(scales)),
        **extra,
    }


def multiscale_layout(multiscale, voxel_size: float) -> dict:
    """The input layout of ``l2s_mj.mapping.MultiScaleConfig`` ``multiscale`` on a map of ``voxel_size``.

    The mapping room's size is (forward, left, up); the network sees (D, H, W) = (up, left, forward).
    Datagen records this layout and the ``learned`` utility checks a checkpoint against it.
    """
    return make_input_layout(
        len(multiscale.levels),
        multiscale.input_shape[1:],
        voxel_size,
        levels=[int(level) for level in multiscale.levels],
        forward_shift=float(multiscale.forward_shift),
        outside_occupancy=float(multiscale.outside_occupancy),
        outside_uncertainty=float(multiscale.outside_uncertainty),
    )


CORE_LAYOUT_FIELDS = ("scales", "grid", "voxel_size", "channels")


def check_input_layout(meta: CheckpointMeta, expected: dict) -> None:
    """Raise L2SError naming the first field where the checkpoint's input layout differs from ``expected``.

    Layouts are dicts from ``make_input_layout`` / ``multiscale_layout``. The core fields (scales,
    grid, voxel_size, channels) must be present on both sides and equal; any further field is
    compared where both sides have it. Numbers compare with a small tolerance.
    """
    layout = meta.input_layout
    for key in CORE_LAYOUT_FIELDS:
        if key not in layout:
            raise L2SError(f"checkpoint input layout: field '{key}' missing from the checkpoint")
        if key not in expected:
            raise L2SError(f"checkpoint input layout: field '{key}' missing from the expected layout")
    for key in [*CORE_LAYOUT_FIELDS, *sorted((set(layout) & set(expected)) - set(CORE_LAYOUT_FIELDS))]:
        have, want = layout[key], expected[key]
        if not _layout_equal(have, want):
            raise L2SError(f"checkpoint input layout: {key} is {have}, the map configuration expects {want}")


def _layout_equal(a, b) -> bool:
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_layout_equal(x, y) for x, y in zip(a, b))
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        return bool(np.isclose(float(a), float(b), rtol=1e-6, atol=1e-9))
    return a == b
