"""How well nodes are registered on simulated colons: share placed, and errors against the true frames.

    .venv/bin/python bench/registration.py MAP [MAP ...] [--compute] [--set cache_dir=runs/cache] [--register pairs=12]

Each MAP is a map folder of a simulated sequence (``colonslam run`` writes its registration.json;
``--compute`` registers a map that has none, with the matcher it was built with). Over the
submaps of nodes of two or more submaps (the reference of each node excluded: it is the frame),
it prints the share registered and, for the registered ones, the rotation error (degrees), the
scale error (|estimated / true - 1|) and the translation error (how far the submap's centre lands
from where the true Sim(3) puts it, over the submap's true extent in the node frame), median and
90th percentile, per map and pooled. Submaps that the loop put in a node whose reference they do
not share wall with (by the sequence's pair labels) are counted apart: nothing can place them
right, and registering one is an error of its own.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from colonslam.errors import ColonSLAMError, one_line  # noqa: E402
from colonslam.io.sequence import read_sequence  # noqa: E402
from colonslam.register.groundtruth import placement_errors, read_submap_frames  # noqa: E402
from colonslam.register.maps import register_map  # noqa: E402
from colonslam.register.pair import RegisterConfig  # noqa: E402
from colonslam.register.store import read_registration, registration_path  # noqa: E402
from colonslam.topo.config import config_for_reuse  # noqa: E402
from colonslam.topo.map import load_map  # noqa: E402
from colonslam.topo.models import Models  # noqa: E402
from colonslam.topo.settings import resolve_settings  # noqa: E402


def _figures(values: list[float], digits: int = 2, percent: bool = False) -> str:
    if not values:
        return "–"
    a = np.asarray(values) * (100 if percent else 1)
    unit = " %" if percent else ""
    return f"{np.median(a):.{digits}f}{unit} / {np.percentile(a, 90):.{digits}f}{unit}"


def register_config(pairs: list[str]) -> RegisterConfig:
    """The default registration settings with ``KEY=VALUE`` overrides (for comparing settings)."""
    fields = {f.name: f.type for f in dataclasses.fields(RegisterConfig)}
    values = {}
    for item in pairs:
        key, _, text = item.partition("=")
        if key not in fields:
            raise SystemExit(f"error: --register {item}: unknown setting (known: {', '.join(fields)})")
        default = getattr(RegisterConfig(), key)
        values[key] = text.lower() in ("1", "true", "yes") if isinstance(default, bool) else type(default)(text)
    return dataclasses.replace(RegisterConfig(), **values)


def measure(folder: str, compute: bool, sets: list[str], register: RegisterConfig | None = None) -> dict:
    tmap = load_map(folder)
    sequence = read_sequence(tmap.sequence_root)
    frames = read_submap_frames(sequence.root)
    seconds = None
    if compute and not registration_path(folder).exists():
        models = Models(resolve_settings(None, sets, base=config_for_reuse(tmap.config)))
        start = time.perf_counter()
        register_map(folder, tmap.nodes, sequence, models.matcher, models.settings.to_dict(), register)
        seconds = time.perf_counter() - start
    regs = read_registration(folder)
    if not regs:
        raise SystemExit(f"error: {folder}: no registration.json (run 'colonslam register {folder}' or pass --compute)")
    labels = sequence.labels
    row = {"map": Path(folder).name if Path(folder).name not in ("map", "") else Path(folder).parent.name,
           "sequence": sequence.name, "submaps": 0, "registered": 0, "covisible": 0, "covisible_registered": 0,
           "wrong_node": 0, "wrong_node_registered": 0, "via": 0, "rotation": [], "scale": [], "translation": [],
           "seconds": seconds, "detail": []}
    for reg in regs.values():
        if len(reg.members) < 2 or list(reg.members) != tmap.nodes[reg.node]:
            continue
        errors = {e.submap: e for e in placement_errors(reg, sequence, frames)}
        for s in reg.members:
            if s == reg.reference:
                continue
            placed = reg.placement(s).registered
            row["submaps"] += 1
            row["registered"] += placed
            covisible = labels is None or labels.covisible(s, reg.reference) or any(
                labels.covisible(s, m) for m in reg.members if m != s)
            key = "covisible" if covisible else "wrong_node"
            row[key] += 1
            row[f"{key}_registered"] += placed
            if placed and s in errors:
                row["via"] += reg.placement(s).via is not None
                row["rotation"].append(errors[s].rotation_deg)
                row["scale"].append(errors[s].scale)
                row["translation"].append(errors[s].translation)
            e = errors.get(s)
            figures = (f"rotation {e.rotation_deg:.2f} deg, scale {100 * e.scale:.1f} %, translation "
                       f"{100 * e.translation:.1f} %" if e is not None else "not registered")
            row["detail"].append(f"{sequence.name} node {reg.node} submap {s} -> {reg.reference}"
                                 f"{'' if covisible else ' (shares no wall)'}: {figures}; {reg.placement(s).note}")
    return row


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("maps", nargs="+", help="map folders of simulated sequences")
    parser.add_argument("--compute", action="store_true", help="register maps that have no registration.json")
    parser.add_argument("--detail", action="store_true", help="also one line per submap: its errors and note")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="with --compute: a matcher option over the map's, e.g. cache_dir=runs/cache")
    parser.add_argument("--register", action="append", default=[], metavar="KEY=VALUE",
                        help="with --compute: a registration setting over the default, e.g. pairs=12")
    args = parser.parse_args(argv)
    register = register_config(args.register)
    try:
        rows = [measure(folder, args.compute, args.set, register) for folder in args.maps]
    except ColonSLAMError as error:
        print(f"error: {one_line(str(error))}", file=sys.stderr)
        return 2
    print("| colon | submaps in multi-submap nodes | registered | of those sharing wall with a member | sharing none, registered "
          "| via another member | rotation ° (median / p90) | scale error | translation / extent |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    total = {k: 0 for k in ("submaps", "registered", "covisible", "covisible_registered", "wrong_node",
                            "wrong_node_registered", "via")}
    pooled: dict[str, list[float]] = {"rotation": [], "scale": [], "translation": []}

    def line(name: str, r: dict) -> str:
        share = f"{r['registered']} ({100 * r['registered'] / max(r['submaps'], 1):.0f} %)"
        return (f"| {name} | {r['submaps']} | {share} | {r['covisible_registered']} of {r['covisible']} | "
                f"{r['wrong_node_registered']} of {r['wrong_node']} | {r['via']} | {_figures(r['rotation'])} | "
                f"{_figures(r['scale'], 1, True)} | {_figures(r['translation'], 1, True)} |")

    for r in rows:
        print(line(r["sequence"], r))
        for k in total:
            total[k] += r[k]
        for k in pooled:
            pooled[k] += r[k]
    if len(rows) > 1:
        print(line(f"**all {len(rows)}**", {**total, **pooled}))
    timed = [r for r in rows if r["seconds"] is not None]
    for r in timed:
        print(f"{r['sequence']}: registered in {r['seconds']:.1f} s")
    if args.detail:
        print("\n".join(line for r in rows for line in r["detail"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
