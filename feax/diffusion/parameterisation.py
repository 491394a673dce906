"""The parameterisation switch: the denoiser predicts x0 (trajectory-centric) or eps (noise-centric).

Either way both estimates exist at every step, each derived from the other through
x_t = sqrt(abar) x0 + sqrt(1 - abar) eps (`shared/specs/feaxdrive.md` section 2).
"""

from __future__ import annotations

from typing import Literal

from torch import Tensor

Parameterisation = Literal["x0", "eps"]
PARAMETERISATIONS = ("x0", "eps")


def _expand(abar: Tensor, like: Tensor) -> Tensor:
    abar = abar.to(like.dtype)
    return abar.view(-1, *([1] * (like.dim() - 1))) if abar.dim() == 1 else abar


def x0_from_eps(x_t: Tensor, eps: Tensor, abar: Tensor) -> Tensor:
    """x0 = (x_t - sqrt(1 - abar) eps) / sqrt(abar).

    Args:
        x_t, eps: (B, H, D).
        abar: (B,) alpha_bar of each row's timestep (or a broadcastable tensor).
    """
    a = _expand(abar, x_t)
    return (x_t - (1 - a).sqrt() * eps) / a.sqrt()


def eps_from_x0(x_t: Tensor, x0: Tensor, abar: Tensor) -> Tensor:
    """eps = (x_t - sqrt(abar) x0) / sqrt(1 - abar).

    Args:
        x_t, x0: (B, H, D).
        abar: (B,) alpha_bar (< 1) of each row's timestep.
    """
    a = _expand(abar, x_t)
    return (x_t - a.sqrt() * x0) / (1 - a).sqrt()


def split_prediction(
    output: Tensor, x_t: Tensor, abar: Tensor, parameterisation: Parameterisation
) -> tuple[Tensor, Tensor]:
    """Both estimates from the network output.

    Args:
        output: (B, H, D) network output, meaning x0_hat or eps_hat by `parameterisation`.
        x_t: (B, H, D) the noisy input.
        abar: (B,) alpha_bar at the input's timestep.

    Returns:
        (x0_hat, eps_hat), each (B, H, D), unclamped.
    """
    if parameterisation == "x0":
        return output, eps_from_x0(x_t, output, abar)
    if parameterisation == "eps":
        return x0_from_eps(x_t, output, abar), output
    raise ValueError(f"unknown parameterisation {parameterisation!r}; choose one of {PARAMETERISATIONS}")
