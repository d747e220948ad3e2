"""Why maps of simulated sequences are wrong: every false positive and false negative with its cause.

    .venv/bin/python bench/false_localizations.py MAP [MAP ...]

Each MAP is a map folder of a simulated sequence (``colonslam run`` output, or a row of
``evaluate --ablation``: ``DIR/maps/<sequence>/<row>``); its sequence is read from the map. The
causes (colonslam/evaluation/diagnosis.py) separate the errors a trigger makes itself from those
it inherits from a node that earlier merges made impure, and the misses the prior hid from those
no trigger caught. Counts are summed over the maps given.
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from colonslam.evaluation.diagnosis import error_causes  # noqa: E402
from colonslam.io.sequence import read_sequence  # noqa: E402
from colonslam.sim.groundtruth import read_covisibility  # noqa: E402
from colonslam.topo.map import load_map  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("maps", nargs="+", help="map folders of simulated sequences")
    args = parser.parse_args(argv)
    total: Counter = Counter()
    for folder in args.maps:
        tmap = load_map(folder)
        if tmap.sequence_root is None:
            print(f"error: {folder}: the map does not name its sequence", file=sys.stderr)
            return 2
        sequence = read_sequence(tmap.sequence_root)
        truth = read_covisibility(tmap.sequence_root)
        total += error_causes(tmap, sequence.labels, truth.places, truth.overlap, truth.place_threshold)
    print(f"{len(args.maps)} map(s)\n\n| outcome | trigger | cause | submaps |\n|---|---|---|---:|")
    for (outcome, trigger, cause), n in sorted(total.items(), key=lambda kv: (kv[0][0], kv[0][1], -kv[1])):
        print(f"| {outcome} | {trigger or '–'} | {cause} | {n} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
