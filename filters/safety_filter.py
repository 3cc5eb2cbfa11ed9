"""The 0.1 name of :mod:`filters.guard.safety_filter`: that module, with a DeprecationWarning; goes in 0.3."""

from filters._legacy import forward

forward(__spec__.name, __name__)
