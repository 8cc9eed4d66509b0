"""Deprecated: moved to :mod:`meshlab_rnn.synth.cad_parts`; this name goes in the next release."""

from meshlab_rnn._moved import reexport

reexport("cad_parts", globals())
