"""The value function V(x, τ; β): the network, its numpy copy for CPU queries (with the BLAS thread
limit and the chunk pool it runs on), the model file, the query options and :class:`ValueFunction`,
the one object every other part of ``filters`` queries."""
