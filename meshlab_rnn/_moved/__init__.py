"""The old homes of moved modules, for one release (package-internal).

``meshlab_rnn/__init__.py`` appends this folder to the package's ``__path__``, so
``import meshlab_rnn.shapes`` still finds ``_moved/shapes.py``, a shim that warns
with a :class:`DeprecationWarning` and re-exports the new module's public names.
The shims live here rather than at the old paths so that the old files stay
deleted in git: its rename detection then carries another branch's edits of
``shapes.py`` or ``depth_scan.py`` into their new homes on merge. Nothing in the
package imports a shim (``tests/test_startup.py``, ``tests/test_moved.py``).
"""

from __future__ import annotations

import importlib
import warnings

#: old module (under ``meshlab_rnn.``) -> its new home
MOVED_MODULES = {
    "shapes": "synth.shapes",
    "cad_parts": "synth.cad_parts",
    "depth_scan": "synth.depth_scan",
    "guided": "gnf",
}


def reexport(old: str, namespace: dict) -> None:
    """Warn that ``meshlab_rnn.<old>`` moved, and copy its new module's public names into ``namespace``."""
    new = f"meshlab_rnn.{MOVED_MODULES[old]}"
    warnings.warn(f"meshlab_rnn.{old} is deprecated: it moved to {new}, import it from there "
                  "(the old name goes in the next release)", DeprecationWarning, stacklevel=3)
    module = importlib.import_module(new)
    names = list(module.__all__)
    namespace.update({n: getattr(module, n) for n in names})
    namespace["__all__"] = names
