"""ColonSLAM: topological SLAM for colonoscopy.

The engine is importable without viser; the explorer lives in the top-level ``explorer`` package.
"""

import cv2  # noqa: F401  -- must be imported before pycolmap, the other order crashes PNG writing

__version__ = "0.1.0"
