"""Sensory features: a fixed random-weight CNN for images (the reference), HOG and a GIST-like
descriptor as alternatives (docs/features.md), binned log ranges for laser scans."""

from topomem.io.features.cnn import RandomCNN
from topomem.io.features.gist import GistFeatures
from topomem.io.features.hog import HOGFeatures
from topomem.io.features.laser import laser_features

# image descriptors by name: cnn is the paper's (--features camera); the others are --features NAME
IMAGE_DESCRIPTORS = {"cnn": RandomCNN, "hog": HOGFeatures, "gist": GistFeatures}


def image_descriptor(name: str, dim: int = 256, seed: int = 0):
    """The image descriptor `name` (IMAGE_DESCRIPTORS) with `dim` outputs, seeded."""
    if name not in IMAGE_DESCRIPTORS:
        raise ValueError(f"unknown image descriptor {name!r}: use {', '.join(IMAGE_DESCRIPTORS)}")
    return IMAGE_DESCRIPTORS[name](dim=dim, seed=seed)


__all__ = ["RandomCNN", "HOGFeatures", "GistFeatures", "IMAGE_DESCRIPTORS", "image_descriptor", "laser_features"]
