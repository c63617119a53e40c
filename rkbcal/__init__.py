"""rkbcal: calibrate DEM parameters of crop seeds against a measured angle of repose."""

__version__ = "0.1.0"
