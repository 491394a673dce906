"""denoisers: see base.py for the interface; built-ins register on import."""
from feax.denoisers.base import Denoiser, DENOISERS

__all__ = ["Denoiser", "DENOISERS"]
