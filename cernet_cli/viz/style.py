"""Colours and sizes shared by the live views and the preview."""

from __future__ import annotations

HISTORY = 1000  # at most this many points of path per letter in the 3-D strips


AXES = ("x", "y", "z")


OBSERVED = (40, 120, 255)  # blue, as the paper's observed lines


PREDICTED = (255, 140, 0)  # orange


FUTURE = (60, 200, 90)


PAST = (170, 90, 220)


TRUTH = (150, 150, 150)


DISTURBED = (230, 30, 30)


ARM = (200, 200, 210)


LAYER_COLORS = [(220, 60, 60), (60, 160, 60), (60, 60, 220), (200, 160, 0), (0, 170, 170), (170, 0, 170)] * 4


JOINT = (90, 90, 105)  # the joints of the arm (its links' origins)


TABLE = (225, 214, 190)  # the table under the letters
