"""Dask graphs and the command line: wiring only, the arithmetic is in stages."""
