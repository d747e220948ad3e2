"""``colonslam live``: the map while the video plays (the mapping side; the explorer follows it).

A source (a video or frame folder through the front end, or an existing sequence replayed at its
recorded times) publishes each finished submap into ``OUT/sequence``; a mapping worker hands it
to ``ColonSLAM.process`` and saves ``OUT/map`` after every decision, as ``colonslam run`` saves its
map once; ``OUT/live.json`` says how far the run is, how late each decision came and what was
skipped. Everything on disk is written atomically, so an interrupted run leaves a valid sequence
and map, and ``--resume`` continues from the last decided submap. Nothing here imports the explorer.
"""

from colonslam.live.run import LiveOptions, LiveResult, run_live

__all__ = ["LiveOptions", "LiveResult", "run_live"]
