"""Robots: the backend interface a robot implements (backend.py), the registry that finds
backends through entry points (registry.py), and the control loop every command drives them
through, with its safety limits (loop.py, safety.py).  Knows nothing of the model.
"""
