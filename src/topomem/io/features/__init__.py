"""Sensory features: a fixed random-weight CNN for images, binned log ranges for laser scans."""

from topomem.io.features.cnn import RandomCNN
from topomem.io.features.laser import laser_features

__all__ = ["RandomCNN", "laser_features"]
