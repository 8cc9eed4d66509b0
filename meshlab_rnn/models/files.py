"""Model files: the ``.npz`` format (arrays plus JSON metadata, no pickle), its version checks, and loading.

One home for what ``cascade.py`` and ``routing.py`` used to share: writing a model
atomically (:func:`write_npz`, :func:`json_array`), reading one without pickles
(:func:`read_model_file`), the formats and their versions (:data:`FORMAT`,
:data:`FORMAT_VERSION`, :data:`ROUTED_FORMAT`, :data:`ROUTED_FORMAT_VERSION`,
:data:`ROUTED_SHARED_VERSION` (specialists that share their stages), :func:`check_version`). The estimators' own ``save`` / ``load`` build on these;
:func:`meshlab_rnn.models.load_any`, which returns whichever model a file holds, sits
beside :func:`~meshlab_rnn.models.load_model` (here it would close an import circle:
this module is below ``cascade.py`` and ``routing.py``, ``load_any`` above them).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..io import atomic_path

__all__ = ["ModelError", "FORMAT", "FORMAT_VERSION", "ROUTED_FORMAT", "ROUTED_FORMAT_VERSION", "ROUTED_SHARED_VERSION",
           "check_version",
           "json_array", "write_npz", "read_model_file"]

#: A single cascade's format name and version (:class:`meshlab_rnn.cascade.CascadeDenoiser`).
FORMAT = "meshlab-rnn-model"
FORMAT_VERSION = 1
#: A routed or gated model's (:class:`meshlab_rnn.routing.RoutedDenoiser`).
ROUTED_FORMAT = "meshlab-rnn-routed"
ROUTED_FORMAT_VERSION = 1
#: A routed model whose specialists share their stages (issue 30): a reader before it refuses the file
#: instead of running the specialists apart.
ROUTED_SHARED_VERSION = 2


class ModelError(ValueError):
    """A model file is missing, corrupt, truncated or incompatible."""


def check_version(card: dict, name, version: int, label: str = "format") -> None:
    """Refuse a model card whose ``format_version`` is not ``version``.

    Raises
    ------
    ModelError
        Naming the file, its version and the one this meshlab-rnn reads.
    """
    if card.get("format_version") != version:
        raise ModelError(f"model {name} has {label} version {card.get('format_version')}, this meshlab-rnn reads {version}")


def json_array(obj) -> np.ndarray:
    return np.frombuffer(json.dumps(obj).encode("utf-8"), dtype=np.uint8)


def write_npz(path, arrays: dict) -> Path:
    path = Path(path)
    if path.suffix != ".npz":
        path = path.with_name(path.name + ".npz")
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **arrays)
    return path


def _read_npz(path) -> dict:
    """The arrays of an ``.npz`` (no pickles), as ``np.load`` gives them, at about half its cost.

    Every member is read in one pass over the zip and parsed from memory by
    :func:`numpy.lib.format.read_array` (``np.load`` opens each member as a file of its own).
    """
    import io
    import zipfile

    with zipfile.ZipFile(path) as z:
        return {n[:-4] if n.endswith(".npy") else n: np.lib.format.read_array(io.BytesIO(z.read(n)), allow_pickle=False)
                for n in z.namelist()}


def read_model_file(path) -> tuple:
    """Read a model ``.npz`` without pickles: ``(name, arrays, metadata card)``.

    Raises
    ------
    ModelError
        If the file is missing, not an npz, or has no readable metadata.
    OSError
        If the file exists but cannot be read (for example ``PermissionError``).
    """
    import zipfile
    import zlib

    name = getattr(path, "name", path)
    try:
        arrays = _read_npz(path)
    except FileNotFoundError:
        raise ModelError(f"model file not found: {name}") from None
    except (zipfile.BadZipFile, zlib.error, EOFError, ValueError) as exc:  # what a file that is not an npz raises
        raise ModelError(f"cannot read model {name}: not a valid model file ({type(exc).__name__})") from None
    # Any other error (PermissionError and other OSErrors, MemoryError) is not about the file's
    # content and propagates as it is.
    try:
        card = json.loads(bytes(arrays["metadata"].astype(np.uint8)).decode("utf-8"))
    except (KeyError, TypeError, ValueError, UnicodeDecodeError) as exc:
        raise ModelError(f"model {name} is corrupt or incompatible: {exc}") from None
    if not isinstance(card, dict) or not str(card.get("format", "")).startswith("meshlab-rnn"):
        raise ModelError(f"{name} is not a meshlab-rnn model")
    return name, arrays, card
