"""Pure functions of arrays and parameters: no paths, no Dask, no globals.

Every stage says its units (px, mm, rad) in its docstring.
"""
