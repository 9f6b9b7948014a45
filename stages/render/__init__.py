"""The simulated rig: a drum on a turntable under a laser sheet, seen by a
calibrated stereo pair. Pure rendering; ``flows/simulate.py`` writes files."""
