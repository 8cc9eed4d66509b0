"""Deprecated: moved to :mod:`meshlab_rnn.synth.shapes`; this name goes in the next release."""

from meshlab_rnn._moved import reexport

reexport("shapes", globals())
