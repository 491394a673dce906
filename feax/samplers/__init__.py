"""samplers: see base.py for the interface; built-ins register on import."""
from feax.samplers.base import Sampler, SamplerStep, SAMPLERS

__all__ = ["Sampler", "SamplerStep", "SAMPLERS"]
