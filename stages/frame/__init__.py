"""Frame level: one stereo pair -> one profile.

detect/ (laser line in one image), rectify, triangulate, laserplane,
profile (the whole frame's route) and vibration (per-frame shift).
"""
