"""slotctl: unsupervised slot discovery, slot dynamics and planning from RGB pushes (SlotTransport / SlotGNN)."""

__version__ = "0.1.0"

__all__ = ["Planner", "Push", "__version__"]


def __getattr__(name: str):
    """`from slotctl import Planner` (plan/api.py), loaded on first use so the command line starts without torch."""
    if name in ("Planner", "Push"):
        from slotctl.plan import api

        return getattr(api, name)
    raise AttributeError(f"module 'slotctl' has no attribute {name!r}")
