"""Evaluation: metric definitions (metrics.py) and per-model evaluation (transport.py)."""
