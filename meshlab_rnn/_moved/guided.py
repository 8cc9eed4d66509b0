"""Deprecated: moved to :mod:`meshlab_rnn.gnf`; this name goes in the next release."""

from meshlab_rnn._moved import reexport

reexport("guided", globals())
