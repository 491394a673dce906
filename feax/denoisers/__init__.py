"""denoisers: see base.py for the interface; built-ins register on import."""

from feax.denoisers.base import DENOISERS, Denoiser
from feax.denoisers.dit import DiTDenoiser
from feax.denoisers.mlp import MLPDenoiser

__all__ = ["Denoiser", "DENOISERS", "DiTDenoiser", "MLPDenoiser"]
