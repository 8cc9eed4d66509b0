"""meshlab-rnn: learned mesh denoising (cascaded RNN normal regression) for PyMeshLab users.

The array core follows the paper's pipeline::

    mesh -> descriptors -> cluster -> regress (x 3 stages) -> vertex update -> mesh

Modules: :mod:`.geometry` (normals, areas, cached topology), :mod:`.normal_filters`
(Eq 3-5), :mod:`.vertex_update` (Eq 13), :mod:`.metrics` (Eq 14-16),
:mod:`.noise`, :mod:`.classical` (BNF/GNF baselines), :mod:`.io` (PyMeshLab I/O).
"""

import logging

__version__ = "0.1.0"

logging.getLogger(__name__).addHandler(logging.NullHandler())

from .validation import MeshValidationError  # noqa: E402
from .meshset_filters import register as register_pymeshlab_filters  # noqa: E402,F401

__all__ = ["__version__", "MeshValidationError"]
