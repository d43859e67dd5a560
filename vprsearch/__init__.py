"""vprsearch: hyperparameter search for visual place recognition models."""
__version__ = "0.1.0"
