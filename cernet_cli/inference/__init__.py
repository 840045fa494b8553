"""Online class inference: the settings (config.py); recognition by synthesis (hypotheses.py,
costs.py, refine.py, temperature.py, calibration.py; batch and live in recognisers.py); the paper's
past reconstruction (reconstruction.py, release.py); the live loop on a robot (live.py).
"""
