"""Learned utility (Hepp et al., ECCV 2018, "Learn-to-Score", section 4.3).

score(p) = f(x(M, p)): the 3D ConvNet ``ScoreNet`` (``l2s_mj.scorenet``) applied to the
multi-scale input x(M, p) of the map around the pose (``l2s_mj.mapping.multiscale_input``:
3 scales x (occupancy, uncertainty) on a camera-aligned 16 x 16 x 8 grid), its output mapped
back to oracle-score units with the checkpoint's target normalisation. The network was trained
to imitate the oracle; it needs no ground truth. The multi-scale configuration (levels, grid,
forward shift, outside values) is read from the checkpoint's input layout and checked against
the map's voxel size on the first score.

Context: ``checkpoint`` (default ``l2s_mj/data/checkpoints/learned.pt``), ``device`` (torch
device, default cpu), ``inference_dtype`` (``INFERENCE_DTYPE_CHOICES``: "auto", the default, is
bfloat16 on a CPU with native bfloat16 arithmetic, AMX or AVX512-BF16, where 64
candidates score about 3x faster with rho within 0.005 (``eval/bench_learned.py``), and float32
elsewhere; "float32" or "bfloat16" pin it). ``resolve_inference_dtype`` is the one place that
decides; the utility's ``inference_dtype`` names the resolved choice.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

from l2s_mj.errors import L2SError
from l2s_mj.mapping import MultiScaleConfig, multiscale_input
from l2s_mj.utilities.base import Utility

CHECKPOINTS_DIR = Path(__file__).resolve().parent.parent / "data" / "checkpoints"  # the shipped checkpoints
DEFAULT_CHECKPOINT = CHECKPOINTS_DIR / "learned.pt"
BATCH = 256
FLOAT32, BFLOAT16, AUTO = "float32", "bfloat16", "auto"
INFERENCE_DTYPE_CHOICES = (AUTO, FLOAT32, BFLOAT16)
BFLOAT16_CPU_FLAGS = ("amx_bf16", "avx512_bf16")


def check_device(device: str):
    """The ``torch.device`` named by ``device`` ("auto": cuda when present, else cpu); an unknown name
    or a GPU this machine does not have is an L2SError."""
    import torch  # torch loads in ~0.6 s: only where a network runs

    if device == AUTO:
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        resolved = torch.device(device)
    except (RuntimeError, TypeError, ValueError):
        raise L2SError(f"device {device!r}: not a torch device (e.g. cpu, cuda, cuda:0)") from None
    if resolved.type == "cuda":
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if count == 0:
            raise L2SError(f"device {device!r}: CUDA is not available on this machine; use --device cpu")
        if resolved.index is not None and resolved.index >= count:
            raise L2SError(f"device {device!r}: this machine has {count} CUDA device(s) (cuda:0 to cuda:{count - 1})")
    elif resolved.type != "cpu":
        raise L2SError(f"device {device!r}: only cpu and cuda devices are supported")
    return resolved


@functools.lru_cache(maxsize=1)
def find_checkpoint(name: str | Path, *folders: Path) -> Path | None:
    """``name`` inside one of ``folders`` (in order), else as a path, else the shipped checkpoint of that
    file name; None when none is a file."""
    for candidate in (*(Path(folder) / name for folder in folders), Path(name), CHECKPOINTS_DIR / name):
        if candidate.is_file():
            return candidate
    return None


def cpu_supports_bfloat16() -> bool:
    """Whether this CPU has native bfloat16 arithmetic (an AMX or AVX512-BF16 flag in /proc/cpuinfo)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return False
    flags = next((line.split(":", 1)[1].split() for line in text.splitlines() if line.startswith("flags")), [])
    return any(flag in flags for flag in BFLOAT16_CPU_FLAGS)


def resolve_inference_dtype(choice: str | None = AUTO, device="cpu") -> str:
    """The precision the learned utility runs in on ``device`` for ``choice`` (None: auto): auto is
    bfloat16 on a CPU with native bfloat16 and float32 elsewhere; bfloat16 asked of a CPU without
    it is an L2SError (it would be emulated, slower than float32, and its numbers another machine's)."""
    choice = AUTO if choice is None else choice
    if not isinstance(choice, str) or choice not in INFERENCE_DTYPE_CHOICES:
        raise L2SError(f"inference dtype {choice!r}: unknown (choose from {', '.join(INFERENCE_DTYPE_CHOICES)})")
    on_cpu = (getattr(device, "type", None) or str(device).partition(":")[0]) == "cpu"
    if choice == AUTO:
        return BFLOAT16 if on_cpu and cpu_supports_bfloat16() else FLOAT32
    if choice == BFLOAT16 and on_cpu and not cpu_supports_bfloat16():
        raise L2SError(f"inference dtype bfloat16: this CPU has no native bfloat16 ({' or '.join(BFLOAT16_CPU_FLAGS)} "
                       "flag in /proc/cpuinfo); use float32 or auto")
    return choice


class LearnedUtility(Utility):
    """ScoreNet prediction of the oracle's score from the multi-scale map input."""

    rescore_batch = 4  # a CPU forward pass of 4 poses costs about one of 1 (oneDNN conv3d)

    def __init__(self, checkpoint=None, device="cpu", inference_dtype: str | None = AUTO):
        import torch  # torch loads in ~0.6 s: only where a network runs

        from l2s_mj.scorenet import load_checkpoint  # imports torch: only where a network runs

        path = Path(DEFAULT_CHECKPOINT if checkpoint is None else checkpoint)
        if not path.is_file():
            raise L2SError(
                f"utility learned: checkpoint {path} not found (train one with `l2s train` or pass checkpoint=...)")
        try:
            self.device = check_device(device)
        except L2SError as error:
            raise L2SError(f"utility learned: {error}") from None
        try:
            self.inference_dtype = resolve_inference_dtype(inference_dtype, self.device)
        except L2SError as error:
            raise L2SError(f"utility learned: {error}") from None
        model, self.meta = load_checkpoint(path, self.device)
        # bfloat16: the folded weights converted once; the same numbers as autocast, which casts them on every call
        self.dtype = torch.bfloat16 if self.inference_dtype == BFLOAT16 else torch.float32
        self.model = model.folded().to(self.dtype)
        self.checkpoint = path
        self.multiscale = self._multiscale_config(MultiScaleConfig)
        self._checked_resolution = None

    def _multiscale_config(self, config_type):
        """The multi-scale input the checkpoint was trained on (its layout's fields; defaults otherwise)."""
        layout = self.meta.input_layout
        defaults = config_type()
        up, left, forward = layout.get("grid", defaults.size[::-1])
        try:
            return config_type(
                levels=tuple(int(level) for level in layout.get("levels", defaults.levels)),
                size=(int(forward), int(left), int(up)),
                forward_shift=float(layout.get("forward_shift", defaults.forward_shift)),
                outside_occupancy=float(layout.get("outside_occupancy", defaults.outside_occupancy)),
                outside_uncertainty=float(layout.get("outside_uncertainty", defaults.outside_uncertainty)),
            )
        except (TypeError, ValueError) as error:
            raise L2SError(f"utility learned: checkpoint {self.checkpoint}: bad input layout ({error})") from None

    def _check_layout(self, voxel_map) -> None:
        from l2s_mj.scorenet import check_input_layout, multiscale_layout  # imports torch: only where a network runs

        resolution = float(voxel_map.grid.resolution)
        if self._checked_resolution == resolution:
            return
        expected = multiscale_layout(self.multiscale, resolution)
        try:
            check_input_layout(self.meta, expected)
        except L2SError as error:
            raise L2SError(f"utility learned: checkpoint {self.checkpoint}: {error}") from None
        self._checked_resolution = resolution

    def _score(self, voxel_map, poses: np.ndarray) -> np.ndarray:
        import torch  # torch loads in ~0.6 s: only where a network runs

        self._check_layout(voxel_map)
        scores = []
        with torch.inference_mode():
            for start in range(0, len(poses), BATCH):
                inputs = multiscale_input(voxel_map, poses[start:start + BATCH], self.multiscale)
                inputs = inputs.to(self.device, self.dtype)
                scores.append(self.model(inputs).float().cpu().numpy())
        return self.meta.denormalise(np.concatenate(scores).astype(np.float64))
