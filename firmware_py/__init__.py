"""torquecomp gateway firmware: frame codec, adaptive laws, the fixed-step loop and the daemon."""

__version__ = "0.1.0"
