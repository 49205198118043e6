"""parsph: two-layer depth-integrated SPH for landslide-generated waves."""

__version__ = "0.1.0"

__all__ = ["__version__"]
