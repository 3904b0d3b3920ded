"""Optional dependencies by use: a command that needs one that is missing names the extra.

The core (what every service imports) stays small; Stable-Baselines3 and sb3-contrib (the
experiment's baselines) and matplotlib (figures) are extras.
"""

from __future__ import annotations

import importlib

#: extra -> the modules it provides (import names)
EXTRAS: dict[str, tuple[str, ...]] = {
    "baselines": ("stable_baselines3", "sb3_contrib"),
    "plots": ("matplotlib",),
}


class MissingExtra(RuntimeError):
    """An optional dependency that a command needs is not installed."""

    def __init__(self, extra: str, purpose: str, module: str) -> None:
        self.extra = extra
        super().__init__(
            f"{purpose} needs the {extra!r} extra ({module} is not installed): "
            f"pip install 'telldrive[{extra}]'"
        )


def require(extra: str, purpose: str) -> None:
    """Import the extra's modules, or raise :class:`MissingExtra` naming it and ``purpose``."""
    for module in EXTRAS[extra]:
        try:
            importlib.import_module(module)
        except ImportError:
            raise MissingExtra(extra, purpose, module) from None
