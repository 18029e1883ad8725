"""Low-light enhancement (DESIGN.md §6): our own small network, trained by `tools/train_enhancer.py` on the
simulator's DARK/LIGHT pairs and shipped as `litnet.onnx`, run with onnxruntime; temporal smoothing per
camera; the simple baselines it is measured against."""

from .runtime import MODEL_PATH, Enhancer, EnhancerError
from .smoothing import TemporalSmoother

__all__ = ["MODEL_PATH", "Enhancer", "EnhancerError", "TemporalSmoother"]
