"""Peers the model is compared against: DMP/ProMP reproduction (dmp.py) and DTW
nearest-neighbour recognition (dtw_nn.py).
"""
