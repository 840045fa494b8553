"""Training: the configuration (config.py), the loop both rules share and ``train`` (loop.py), the rules (rules/)."""
