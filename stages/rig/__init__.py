"""Rig level: calibration of the stereo rig and turntable, and the
single-image cylinder gauge."""
