"""Deprecated: moved to :mod:`meshlab_rnn.synth.depth_scan`; this name goes in the next release."""

from meshlab_rnn._moved import reexport

reexport("depth_scan", globals())
