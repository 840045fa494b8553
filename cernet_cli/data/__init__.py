"""Trajectory datasets: the format and its validation (dataset.py), the built-in alphabet
(alphabet.py), importers (pbdlib.py) and the ground truth a model is scored against (truth.py).
"""
