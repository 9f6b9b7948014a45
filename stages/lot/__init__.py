"""Lot level: statistics over a lot's parts, detector comparisons, charts."""
