"""The error type every feax command reports to the user as one line (no traceback unless --debug).

Lowest layer of the package (beside `feax.types` and `feax.io`), so any module may raise it;
`feax.cli` turns it into ``feax: error: <message>``.
"""

from __future__ import annotations


class FeaxError(Exception):
    """An error reported to the user as one line (no traceback unless --debug)."""
