"""The network and everything that computes with it: the paper's equations (network.py), their
hand-written BPTT (bptt.py), the numba live-inference kernel (kernels.py), checkpoints and the
stepping memory a loop drives (checkpoint.py, memory.py).  Pure: no robot code, no CLI.
"""
