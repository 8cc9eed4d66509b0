"""The ``meshlab-rnn`` command.

Subcommands: ``demo``, ``apply``, ``batch``, ``noise``, ``train``, ``evaluate``,
``info`` and ``benchmark`` (which needs the ``eval`` extra, matplotlib, for its
figures). Run ``meshlab-rnn SUBCOMMAND --help`` for each.

Exit codes: 0 success; 1 some files of a batch failed, or an unexpected
internal error; 2 usage errors and bad input (missing or unreadable file,
existing output without ``--overwrite``, bad model); 130 interrupted.
Every error is one line ``meshlab-rnn: error: ...`` on stderr; ``--verbose``
adds the traceback of unexpected errors.

The package: :mod:`.parser` (the options, :func:`main`), one module per family of
commands (:mod:`.apply`: apply, noise, batch; :mod:`.model`: train, info;
:mod:`.inspect`: demo, evaluate, preview, benchmark), and :mod:`.base`, what they share.
"""

from .parser import build_parser, main

__all__ = ["main", "build_parser"]
