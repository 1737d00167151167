"""The package's one error type for bad input, at the bottom of the import graph.

Every layer may raise it (parameter declarations, scenario and campaign readers, the CLI);
nothing here imports anything from the package.
"""

from __future__ import annotations


class ConfigError(ValueError):
    """A scenario, campaign or parameter is malformed; the message is one line naming the key."""
