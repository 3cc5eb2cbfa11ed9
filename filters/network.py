"""The 0.1 name of :mod:`filters.model.network`: that module, with a DeprecationWarning; goes in 0.3."""

from filters._legacy import forward

forward(__spec__.name, __name__)
