"""cernet's built-in robot backends (installed as ``cernet_backends``), one folder per robot.

They are registered through the ``cernet.backends`` entry-point group, exactly as a third-party
plugin would be (see pyproject.toml), and they know nothing of the model.
"""
