"""The value function V(x, τ; β): the network, its numpy copy for CPU queries, the model file and
:class:`ValueFunction`, the one object every other part of ``filters`` queries."""
