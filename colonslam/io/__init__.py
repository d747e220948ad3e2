"""Data model, sequence and point-cloud formats, importers."""

from colonslam.io.labels import format_labels, parse_labels, read_labels, write_labels
from colonslam.io.model import Camera, CovisibilityLabels, Keyframe, Sequence, Submap
from colonslam.io.sequence import read_sequence, write_sequence, write_sequence_metadata

__all__ = ["Camera", "CovisibilityLabels", "Keyframe", "Sequence", "Submap", "format_labels",
           "parse_labels", "read_labels", "read_sequence", "write_labels", "write_sequence",
           "write_sequence_metadata"]
