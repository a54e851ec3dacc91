"""PyTorch reference implementation of the ctadepth network (see shared spec, docs/checkpoint.md)."""
from .config import ModelConfig  # noqa: F401
from .model import CTADepth, trace_names  # noqa: F401
