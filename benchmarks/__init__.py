"""The benchmark scripts: measurements of the library, not part of it (not in the wheel).

Run one from the repository root as ``python benchmarks/NAME.py`` or ``python -m benchmarks.NAME``.
They import each other as ``benchmarks.NAME``; a script that does puts the repository root on
``sys.path`` when it runs as a file. They use the public API of ``filters`` and ``safe_envs`` only
(``tests/test_layering.py`` checks it). The records a model's JSON keeps are written by library
commands (``python -m filters.assurance.path_tolerance``, ``python -m filters.assurance.grid_agreement``),
which the scripts of the same names call.
"""
