"""The library's version (``torchrl_simmetric.__version__``), in a module of its own so that the
lowest layers (run folders' summaries) can record it."""

__version__ = "0.3.0"
