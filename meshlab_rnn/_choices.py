"""Names the CLI, the batch and its jobs share: methods, specialists, formats, the report's name.

Plain constants without imports, so that building the ``meshlab-rnn`` parser (and so
``--help``, ``--version`` and ``apply``) does not import :mod:`meshlab_rnn.batch` and its
executors. :mod:`meshlab_rnn.batch` and :mod:`meshlab_rnn.jobs` re-export them.
"""

METHODS = ("rnn", "bnf", "gnf")
"""Denoising methods of a batch: the learned cascade, bilateral and guided normal filtering."""

DEFAULT_PATTERNS = ("*.ply", "*.obj", "*.off", "*.stl")
"""Files a batch picks up by default."""

MESH_EXTENSIONS = ("ply", "obj", "off", "stl", "wrl", "dae", "ctm", "x3d", "3ds", "3mf")
"""Triangle-mesh formats PyMeshLab both reads and writes."""

WRITE_ONLY_EXTENSIONS = ("u3d", "idtf", "json")
"""Formats PyMeshLab writes but cannot read back."""

#: Specialists of the shipped models (``--specialist``).
SPECIALISTS = ("organic", "cad")

REPORT_NAME = "meshlab-rnn-report.json"
"""Default report file, written into the output folder."""
