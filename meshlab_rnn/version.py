"""The package's version, in a module that imports nothing (cards and reports record it)."""

__version__ = "0.1.0"
