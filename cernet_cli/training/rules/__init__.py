"""The training rules, one file each: bptt.py (BPTT + Adam, the paper's Eq. 7) and release.py (the authors' released regime); each a ``training.loop.Rule``."""
