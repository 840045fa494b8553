"""cernet-plotter: an example third-party cernet backend, a GRBL pen plotter over serial.

Registered under the ``cernet.backends`` entry-point group as ``plotter`` (see pyproject.toml);
nothing here is imported until cernet loads the backend.
"""

from .backend import PlotterBackend

__all__ = ["PlotterBackend"]
__version__ = "0.1.0"
