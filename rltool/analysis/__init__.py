"""Analysis of stored runs: change points, scoring against the truth, seed statistics, tables, plots.

Reads the store only through :mod:`rltool.store.read`; every function here takes DataFrames or
arrays, so it runs the same from a notebook as from the CLI.
"""
