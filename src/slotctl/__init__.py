"""slotctl: unsupervised slot discovery, slot dynamics and planning from RGB pushes (SlotTransport / SlotGNN)."""

__version__ = "0.1.0"
