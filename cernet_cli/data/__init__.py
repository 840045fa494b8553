"""Trajectory datasets: the format and its validation (dataset.py), the built-in alphabet
(alphabet.py), importers (pbdlib.py) and the reference a model is scored against (reference.py).
"""
