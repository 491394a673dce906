"""encoders: see base.py for the interface; built-ins register on import."""

from feax.encoders.base import ENCODERS, SceneEncoder
from feax.encoders.bev import BEVRasterEncoder
from feax.encoders.cached import CachedFeatureEncoder
from feax.encoders.ego import EGO_DIM, EgoStatusEncoder, ego_status_features
from feax.encoders.vector import VectorSceneEncoder

__all__ = [
    "SceneEncoder",
    "ENCODERS",
    "BEVRasterEncoder",
    "CachedFeatureEncoder",
    "EgoStatusEncoder",
    "VectorSceneEncoder",
    "ego_status_features",
    "EGO_DIM",
]
