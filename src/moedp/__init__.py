"""moedp: Mixture-of-Experts enhanced Diffusion Policy."""

__version__ = "0.1.0"
