"""meshlab-rnn: learned mesh denoising (cascaded RNN normal regression) for PyMeshLab users.

The array core follows the paper's pipeline::

    mesh -> descriptors -> cluster -> regress (x 3 stages) -> vertex update -> mesh

Modules: :mod:`.geometry` (normals, areas, cached topology), :mod:`.normal_filters`
(Eq 3-5), :mod:`.vertex_update` (Eq 13), :mod:`.metrics` (Eq 14-16),
:mod:`.noise`, :mod:`.classical` (BNF/GNF baselines), :mod:`.io` (PyMeshLab I/O).
"""

import logging
import os as _os

from .version import __version__

logging.getLogger(__name__).addHandler(logging.NullHandler())

# The moved modules' old names (``meshlab_rnn.shapes``, ``.cad_parts``, ``.depth_scan``,
# ``.guided``) resolve to deprecation shims in ``_moved/`` for one release; see its docstring.
__path__.append(_os.path.join(__path__[0], "_moved"))  # noqa: F821 - the package's own __path__

__all__ = ["__version__", "MeshValidationError", "NotFittedError", "denoise"]


def __getattr__(name):
    # Lazy: ``import meshlab_rnn`` (and so ``meshlab-rnn --help``) must not pay for numpy,
    # scipy, scikit-learn or PyMeshLab; the names below load their module on first use.
    if name == "MeshValidationError":
        from .validation import MeshValidationError

        return MeshValidationError
    if name == "NotFittedError":
        from ._estimator import NotFittedError

        return NotFittedError
    if name == "denoise":  # numpy arrays, a trimesh or an Open3D mesh: one call (meshlab_rnn.api)
        from .api import denoise

        return denoise
    if name == "register_pymeshlab_filters":
        from .meshset_filters import register

        return register
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
