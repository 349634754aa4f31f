"""Trainers: one loop (loop.py) and what each model adds (transport.py, later dynamics.py)."""
