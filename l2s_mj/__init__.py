"""l2s-mj: a MuJoCo benchmark for exploring unknown 3D scenes with view utilities (Learn-to-Score)."""

__version__ = "0.1.0"
