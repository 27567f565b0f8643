"""Data layer: the episode store (robomimic HDF5) and training windows. No torch."""

from dynaguide.data.store import Episode, EpisodeReader, EpisodeWriter, dataset_fingerprint
from dynaguide.data.windows import WindowIndex

__all__ = ["Episode", "EpisodeReader", "EpisodeWriter", "WindowIndex", "dataset_fingerprint"]
