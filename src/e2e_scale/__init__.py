"""e2e-scale: data scaling laws for end-to-end driving, as a pipeline of on-disk stages."""

__version__ = "0.1.0"
