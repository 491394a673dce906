"""samplers: see base.py for the interface; built-ins register on import."""

from feax.samplers.base import SAMPLERS, Sampler, SamplerStep, gaussian_log_prob
from feax.samplers.ddim import DDIMSampler
from feax.samplers.ddpm import DDPMSampler

__all__ = ["Sampler", "SamplerStep", "SAMPLERS", "DDIMSampler", "DDPMSampler", "gaussian_log_prob"]
