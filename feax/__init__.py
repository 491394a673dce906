"""feax: feasibility-aware, trajectory-centric diffusion planning (FeaXDrive) on PyTorch Lightning."""

__version__ = "0.1.0"
