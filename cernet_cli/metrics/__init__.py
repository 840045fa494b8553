"""Scores: DTW as the paper computes it (dtw.py), recovery after a disturbance (recovery.py),
recognition statistics (recognition.py).
"""
