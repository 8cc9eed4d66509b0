"""``python -m meshlab_rnn.cli``: the ``meshlab-rnn`` command."""

import sys

from .parser import main

sys.exit(main())
