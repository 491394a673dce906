"""Imports every built-in component kind, so each registers itself (and LightningCLI short names resolve)."""
import feax.denoisers  # noqa: F401
import feax.encoders  # noqa: F401
import feax.guidance  # noqa: F401
import feax.regularisers  # noqa: F401
import feax.rewards  # noqa: F401
import feax.samplers  # noqa: F401
