"""Online class inference by past reconstruction (paper Sec. 3, Eq. 10): the settings
(config.py), the engine and batch recognition (engine.py) and the live loop on a robot (live.py).
"""
