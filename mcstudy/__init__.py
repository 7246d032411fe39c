"""mcstudy: Monte Carlo reliability and observability of platform INS calibration.
(placeholder docstring, conventions to follow)
"""
__version__ = "0.1.0"
