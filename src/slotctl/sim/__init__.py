"""The robosuite pushing world. Knows nothing of models; imports the simulator lazily (see scene.py)."""
