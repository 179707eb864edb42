"""Sensory features: a fixed random-weight CNN for images, binned log ranges for laser scans."""

from .cnn import RandomCNN
from .laser import laser_features

__all__ = ["RandomCNN", "laser_features"]
