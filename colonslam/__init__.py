"""ColonSLAM: topological SLAM for colonoscopy.

The engine is importable without viser and never imports the explorer (the ``colonslam_explorer``
package, kept in the repository's explorer/ folder).
"""

import cv2  # noqa: F401  -- must be imported before pycolmap, the other order crashes PNG writing

__version__ = "0.1.0"
