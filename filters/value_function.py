"""The 0.1 name of :mod:`filters.model.value_function`: that module, with a DeprecationWarning; goes in 0.3."""

from filters._legacy import forward

forward(__spec__.name, __name__)
