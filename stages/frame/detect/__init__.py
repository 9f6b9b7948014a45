"""Laser-line detectors: one centre per image row, with quality flags."""
