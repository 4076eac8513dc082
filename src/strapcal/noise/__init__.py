"""Noise of a static IMU record: overlapping Allan deviation and the noise terms fitted to it.

:mod:`strapcal.noise.allan` computes the curve, :mod:`strapcal.noise.terms` fits the white noise
density ``N``, bias instability ``B`` (with its ``tau``) and random walk ``K`` with uncertainties.
"""
