"""Imports every built-in component kind, so each registers itself (and LightningCLI short names resolve)."""

import feax.denoisers
import feax.encoders
import feax.guidance
import feax.regularisers
import feax.rewards
import feax.samplers
import feax.selectors  # noqa: F401
