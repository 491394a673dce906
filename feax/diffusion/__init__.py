"""The diffusion process: noise schedules and the x0 / eps parameterisation."""

from feax.diffusion.parameterisation import (
    PARAMETERISATIONS,
    Parameterisation,
    eps_from_x0,
    split_prediction,
    x0_from_eps,
)
from feax.diffusion.schedules import NoiseSchedule, cosine_betas, linear_betas

__all__ = [
    "NoiseSchedule",
    "cosine_betas",
    "linear_betas",
    "Parameterisation",
    "PARAMETERISATIONS",
    "eps_from_x0",
    "x0_from_eps",
    "split_prediction",
]
