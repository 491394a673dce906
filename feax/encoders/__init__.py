"""encoders: see base.py for the interface; built-ins register on import."""
from feax.encoders.base import SceneEncoder, ENCODERS

__all__ = ["SceneEncoder", "ENCODERS"]
