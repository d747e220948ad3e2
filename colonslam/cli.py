"""The ``colonslam`` command. Thin by design: parse arguments, call one stage function, map errors.

Each subcommand names its handler as "module:function"; the module is imported only when that
subcommand runs, so ``colonslam --help`` and ``colonslam info`` never load torch.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from colonslam import __version__
from colonslam.errors import ESCAPE_NAMES, ColonSLAMError, ConfigError, one_line, short
from colonslam.threads import configure_threads, default_threads, usable_cores


def _add_simulate(sub) -> None:
    p = sub.add_parser("simulate", help="simulate a colonoscopy: a sequence with ground truth")
    p.add_argument("--out", required=True, help="output sequence folder (or a folder of sequences for 'paper')")
    p.add_argument("--profile", default="demo", help="tiny | demo | paper (default: demo)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--mesh", nargs="+", help="CT-derived colon surface(s): VTK or PLY")
    p.add_argument("--centerline", help="midline path JSON matching --mesh")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output folder")
    p.add_argument("--config", help="TOML file overriding simulation defaults (a [sim] table or top level)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override one option, e.g. render.width=640 or trajectory.num_submaps=20")
    p.add_argument("--vary", action="store_true",
                   help="draw anatomy, appearance, optics, resolution and pace from the seed (varied training colons)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("--seeds", metavar="A-B", help="one sequence per seed into OUT/seed_<n> (e.g. 1000-1049 or 1,5,7-9), "
                                               "on Ray when it is installed; existing ones are kept")
    _add_executor_flags(p, "the seeds")
    p.set_defaults(entry="colonslam.commands.simulate:simulate_command")


def _add_executor_flags(p, pieces: str, ray_by_default: bool = True) -> None:
    how = "" if ray_by_default else " (gives Ray; default: sequential)"
    p.add_argument("--workers", type=int, help=f"run at most this many of {pieces} at once{how}")
    p.add_argument("--address", help=f"run {pieces} on this Ray cluster (e.g. HEAD:6379 or auto)")
    if ray_by_default:
        p.add_argument("--sequential", action="store_true", help=f"no Ray: {pieces} one after another here")


def _add_relabel(sub) -> None:
    p = sub.add_parser("relabel", help="re-derive a simulated sequence's labels and ground truth (no rendering)")
    p.add_argument("sequence", help="a folder written by `colonslam simulate`")
    p.add_argument("--mesh", nargs="+", help="the CT surface(s) it was simulated in, if not the procedural colon")
    p.add_argument("--centerline", help="midline path JSON matching --mesh")
    p.add_argument("--config", help="TOML file with ground-truth settings (a [ground_truth] table)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override one ground-truth option, e.g. place_threshold=0.6")
    p.set_defaults(entry="colonslam.commands.relabel:relabel_command")


def _add_run(sub) -> None:
    p = sub.add_parser("run", help="build the topological map of a sequence")
    p.add_argument("sequence")
    p.add_argument("--out", required=True, help="map folder to write")
    p.add_argument("--overwrite", action="store_true", help="replace the map already in --out")
    p.add_argument("--mode", default=None,
                   help="full | network | retrieval | lightglue | voting (default: full, or the config file's)")
    p.add_argument("--no-prior", action="store_true", help="search all nodes, not only m hops around")
    p.add_argument("--config", help="TOML file overriding configuration defaults")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override one option")
    p.add_argument("--no-register", action="store_true",
                   help="do not place each node's submaps in one frame afterwards (registration.json)")
    p.set_defaults(entry="colonslam.commands.run:run_command")


def _add_register(sub) -> None:
    p = sub.add_parser("register", help="place each node's submaps of a map in one 3D frame (registration.json)")
    p.add_argument("map")
    p.add_argument("--sequence", help="the map's sequence, when it is not where map.json says")
    p.add_argument("--recompute", action="store_true", help="register every node again, reusing nothing")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override one of the map's matcher options, e.g. cache_dir=runs/cache")
    p.set_defaults(entry="colonslam.commands.register:register_command")


def _add_batch(sub) -> None:
    p = sub.add_parser("batch", help="map many sequences at once (Ray: this machine, or a cluster with --address)")
    p.add_argument("sequences", nargs="+", metavar="SEQUENCE",
                   help="sequence folders, videos or frame folders (cut by the front end first), or folders of these")
    p.add_argument("--out", required=True, help="folder for one map folder per sequence, logs/ and the summary")
    p.add_argument("--mode", default=None, help="as for run (default: full, or the config file's)")
    p.add_argument("--no-prior", action="store_true", help="search all nodes, not only m hops around")
    p.add_argument("--config", help="TOML file overriding configuration defaults")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override one option")
    p.add_argument("--cpus-per-task", type=float, default=1.0, help="CPUs Ray reserves per sequence (default 1)")
    p.add_argument("--gpus-per-task", type=float, default=None,
                   help="GPU fraction per sequence (default: 0.25 when the cluster has GPUs, else 0)")
    p.add_argument("--retries", type=int, default=2, help="reruns of a task whose worker died (default 2)")
    v = p.add_argument_group("videos", "inputs that are video files or frame folders go through 'colonslam video' "
                                        "first, with these options")
    v.add_argument("--camera", help="camera JSON for every video (default: a guessed fisheye)")
    v.add_argument("--crop", metavar="X,Y,W,H", help="use only this rectangle of each frame (pixels)")
    v.add_argument("--fps", type=float, help="frame rate of frame folders (default 25)")
    v.add_argument("--video-config", help="TOML file of front-end options (a [video] table or top level)")
    v.add_argument("--video-set", action="append", default=[], metavar="KEY=VALUE",
                   help="override one front-end option, e.g. tracking.max_keypoints=256")
    _add_executor_flags(p, "the sequences")
    p.set_defaults(entry="colonslam.commands.batch:batch_command")


def _add_localize(sub) -> None:
    p = sub.add_parser("localize", help="localize a second exploration against a saved map")
    p.add_argument("map")
    p.add_argument("sequence")
    p.add_argument("--out", required=True, help="where to write the reuse decisions")
    p.add_argument("--start-node", type=int, help="node the second exploration starts in (default: search all)")
    p.add_argument("--config", help="TOML file overriding the map's recorded configuration")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.set_defaults(entry="colonslam.commands.localize:localize_command")


def _add_evaluate(sub) -> None:
    p = sub.add_parser("evaluate", help="precision/recall of a map, or the ablation table")
    p.add_argument("maps", nargs="*", help="map folder(s) to score against their sequence's labels")
    p.add_argument("--labels", help="labels.txt to use instead of the sequence's own")
    p.add_argument("--ablation", nargs="+", metavar="SEQUENCE", help="run every method variant on these")
    p.add_argument("--rows", metavar="KEYS",
                   help="with --ablation: only these rows, comma-separated (e.g. retrieval,network+prior,full+prior; "
                        "default: all seven); a later run with more rows into the same --out reuses these")
    p.add_argument("--sweep", nargs="+", metavar="SEQUENCE", help="precision/recall over th_sim on these")
    p.add_argument("--sweep-modes", default="network,retrieval", help="modes to sweep (default: network,retrieval)")
    _add_executor_flags(p, "the ablation's sequences", ray_by_default=False)
    p.add_argument("--ceiling", nargs="+", metavar="SEQUENCE",
                   help="simulated sequences: run the loop with the ground truth as L and as LightGlue "
                        "(what a perfect localizer scores against the labels)")
    p.add_argument("--noise", default="0", metavar="SIGMAS",
                   help="with --ceiling: comma-separated noise levels added to the ground-truth scores (default 0)")
    p.add_argument("--out", help="folder for tables and figures")
    p.add_argument("--config", help="TOML file overriding configuration defaults")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.set_defaults(entry="colonslam.commands.evaluate:evaluate_command")


def _add_explore(sub) -> None:
    p = sub.add_parser("explore", help="serve a map in the browser")
    p.add_argument("map")
    p.add_argument("--labels", help="labels.txt to colour localizations by correctness")
    p.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=8080, help="port (default 8080; the next free one if taken)")
    p.add_argument("--token", help="access token for the URL (default: $COLONSLAM_EXPLORER_TOKEN, else random "
                                   "per launch)")
    p.add_argument("--allow-host", action="append", metavar="NAME",
                   help="another name the browser may use for this machine (e.g. a proxy's); repeatable")
    p.add_argument("--annotate", action="store_true",
                   help="label places in the browser, written to --labels FILE after every click")
    p.add_argument("--correct", action="store_true",
                   help="move/split/merge in the browser, saved as a new map version (MAP is never changed)")
    p.add_argument("--corrections-out", metavar="DIR", help="folder of the corrected map (default: MAP-corrected)")
    p.add_argument("--localization", metavar="DIR", help="a second exploration localized in MAP ('colonslam localize')")
    p.add_argument("--user", help="name recorded with labels and corrections (default: your login name)")
    p.set_defaults(entry="colonslam_explorer.command:explore_command")


def _add_train(sub) -> None:
    p = sub.add_parser("train", help="train the localization network L")
    p.add_argument("--sequences", nargs="+", help="labelled training sequences")
    p.add_argument("--self-supervised", nargs="+", metavar="SEQUENCE",
                   help="instead: fine-tune on unlabelled sequences, one exploration each (pairs from the SLAM "
                        "structure: same submap = same place, other exploration = other place)")
    p.add_argument("--init", help="checkpoint to start from: with --self-supervised its whole network (default: the "
                   "shipped one); with --sequences its backbone, under a fresh head")
    p.add_argument("--val", nargs="+", required=True,
                   help="validation sequences (labelled; with --self-supervised labels are optional)")
    p.add_argument("--out", required=True, help="checkpoint file to write")
    p.add_argument("--overwrite", action="store_true",
                   help="replace --out even when it is not a checkpoint (an existing checkpoint is always replaced)")
    p.add_argument("--cache-dir", help="folder keeping the frozen trunk's activations across runs")
    _add_executor_flags(p, "the sequences' trunk activations", ray_by_default=False)
    p.add_argument("--config", help="TOML file overriding training defaults ([train] table)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override one option, e.g. max_epochs=4 or backbone.pooling=\"avg\"")
    p.set_defaults(entry="colonslam.commands.train:train_command")


def _add_import_colmap(sub) -> None:
    p = sub.add_parser("import-colmap", help="turn COLMAP sparse models into a sequence")
    p.add_argument("sparse_dir", help="folder of sparse models (0/, 1/, ... text or binary)")
    p.add_argument("images_dir", help="folder holding the images the models register")
    p.add_argument("out", help="sequence folder to write")
    p.add_argument("--link", action="store_true", help="hard-link images instead of copying")
    p.add_argument("--fps", type=float, help="video frame rate, for keyframe timestamps")
    p.set_defaults(entry="colonslam.commands.import_colmap:import_colmap_command")


def _add_export(sub) -> None:
    p = sub.add_parser("export", help="export node point clouds as PLY")
    p.add_argument("map")
    p.add_argument("--node", type=int, help="node id to export")
    p.add_argument("--out", help="PLY file for --node")
    p.add_argument("--all", metavar="DIR", help="write one PLY per node into DIR")
    p.add_argument("--colors", choices=["image", "submap"], default="image")
    p.add_argument("--frame", choices=["node", "submap"], default="node",
                   help="node (default): the registered submaps in the node's frame (registration.json), each "
                        "submap's transform in the PLY header; submap: every submap in its own frame")
    p.set_defaults(entry="colonslam_explorer.command:export_command")


def _add_video(sub) -> None:
    p = sub.add_parser("video", help="turn a colonoscopy video (or a folder of frames) into a sequence of submaps")
    p.add_argument("input", help="video file (mp4, avi, mov: what OpenCV reads) or a folder of frames")
    p.add_argument("--out", required=True, help="sequence folder to write")
    p.add_argument("--camera", help="camera JSON (sequence.json's camera object); default: a guessed fisheye")
    p.add_argument("--fps", type=float, help="frame rate of a frame folder (default 25), or override the video's")
    p.add_argument("--crop", metavar="X,Y,W,H", help="use only this rectangle of each frame (pixels)")
    p.add_argument("--stride", type=int, help="process every n-th frame (default: about 12.5 frames per second)")
    p.add_argument("--max-frames", type=int, help="stop after this many input frames")
    p.add_argument("--quality", action="store_true", help="every frame, 1024 keypoints at 640 px (slower)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output folder")
    p.add_argument("--restart", action="store_true", help="discard an interrupted run instead of resuming it")
    p.add_argument("--config", help="TOML file overriding front-end defaults (a [video] table or top level)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override one option, e.g. tracking.max_keypoints=1024 or triage.min_sharpness=0.4")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(entry="colonslam.commands.video:video_command")


def _add_live(sub) -> None:
    p = sub.add_parser("live", help="map a video while it plays and show the map in the browser as it grows")
    p.add_argument("input", help="video file, folder of frames, or a sequence folder (replayed at its recorded times)")
    p.add_argument("--out", required=True, help="folder of the live run: sequence/, map/ (saved after every "
                                                "decision) and live.json")
    p.add_argument("--resume", action="store_true", help="continue the interrupted live run in --out")
    p.add_argument("--overwrite", action="store_true", help="start over, replacing the live run in --out")
    p.add_argument("--as-fast-as-possible", action="store_true",
                   help="do not wait for the video's own time (nothing is skipped for being late)")
    p.add_argument("--speed", type=float, default=1.0, help="video seconds per second when played (default 1)")
    v = p.add_argument_group("video", "for a video or frame folder: the front end's options, as for 'colonslam video'")
    v.add_argument("--camera", help="camera JSON (sequence.json's camera object); default: a guessed fisheye")
    v.add_argument("--crop", metavar="X,Y,W,H", help="use only this rectangle of each frame (pixels)")
    v.add_argument("--fps", type=float, help="frame rate of a frame folder (default 25), or override the video's")
    v.add_argument("--stride", type=int, help="process every n-th frame (default: about 12.5 frames per second)")
    v.add_argument("--max-frames", type=int, help="stop after this many input frames")
    v.add_argument("--video-config", help="TOML file of front-end options (a [video] table or top level)")
    v.add_argument("--video-set", action="append", default=[], metavar="KEY=VALUE",
                   help="override one front-end option, e.g. tracking.max_keypoints=256")
    m = p.add_argument_group("map", "the loop's options, as for 'colonslam run'")
    m.add_argument("--mode", default=None, help="full | network | retrieval | lightglue | voting (default: full)")
    m.add_argument("--no-prior", action="store_true", help="search all nodes, not only m hops around")
    m.add_argument("--config", help="TOML file overriding the loop's defaults (a [slam] table or top level)")
    m.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override one loop option")
    e = p.add_argument_group("explorer", "the browser view, as for 'colonslam explore'")
    e.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1: this machine only)")
    e.add_argument("--port", type=int, default=8080, help="port (default 8080; the next free one if taken)")
    e.add_argument("--token", help="access token for the URL (default: $COLONSLAM_EXPLORER_TOKEN, else random)")
    e.add_argument("--allow-host", action="append", metavar="NAME", help="another name the browser may use")
    e.add_argument("--no-explorer", action="store_true", help="map only, no browser view (one line per decision)")
    p.add_argument("--quiet", action="store_true", help="no line per decision")
    p.set_defaults(entry="colonslam_explorer.command:live_command")


def _add_simulate_video(sub) -> None:
    p = sub.add_parser("simulate-video", help="simulate a continuous colonoscopy video with tracking ground truth")
    p.add_argument("--out", required=True, help="output folder (video, ground truth, the simulated SLAM's sequence)")
    p.add_argument("--profile", default="tiny", help="tiny | demo (default: tiny)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--submaps", type=int, help="length of the exploration in simulated-SLAM submaps")
    p.add_argument("--fps", type=float, default=25.0, help="video frame rate (default 25)")
    p.add_argument("--format", choices=["frames", "mp4"], default="frames", help="a frame folder or an mp4 file")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output folder")
    p.add_argument("--config", help="TOML file overriding simulation defaults (a [sim] table or top level)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override one simulation option")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(entry="colonslam.commands.simulate_video:simulate_video_command")


def _add_snapshot(sub) -> None:
    p = sub.add_parser("snapshot", help="a self-contained HTML file of a map, for sharing (no server needed)")
    p.add_argument("map")
    p.add_argument("--out", required=True, help="HTML file to write")
    p.add_argument("--labels", help="labels.txt to colour localizations by correctness")
    p.add_argument("--max-mb", type=float, default=8.0, help="size budget in MB (default 8): thumbnails shrink to fit")
    p.add_argument("--thumbs", type=int, default=4, help="keyframe thumbnails per submap (default 4)")
    p.set_defaults(entry="colonslam_explorer.command:snapshot_command")


def _add_info(sub) -> None:
    p = sub.add_parser("info", help="summarise a sequence folder")
    p.add_argument("sequence")
    p.add_argument("--no-check-images", action="store_true", help="skip decoding every image")
    p.set_defaults(entry="colonslam.commands.info:info_command")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="colonslam", description="Topological SLAM for colonoscopy.")
    parser.add_argument("--version", action="version", version=f"colonslam {__version__}")
    parser.add_argument("--threads", type=int,
                        help=f"CPU threads: whole LightGlue, descriptor and pre-filter calls side by side, torch at one "
                             f"thread per call; training steps use them inside torch (default: the usable cores, "
                             f"at most 4; here {default_threads()})")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add in (_add_simulate, _add_relabel, _add_run, _add_register, _add_batch, _add_localize, _add_evaluate, _add_explore,
                _add_train, _add_import_colmap, _add_export, _add_snapshot, _add_video, _add_simulate_video,
                _add_live, _add_info):
        add(sub)
    return parser


def _resolve(entry: str):
    module_name, function = entry.split(":")
    return getattr(importlib.import_module(module_name), function)


def _tolerate_any_path() -> None:
    """Print file names that are not valid UTF-8 (an old Latin-1 disk) escaped as ``\xfc``, instead of crashing."""
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.reconfigure(errors=ESCAPE_NAMES)
        except (AttributeError, ValueError, OSError):  # not a text file (a test's capture, a closed pipe)
            pass


def _silence_stdout() -> None:
    """The reader of our output went away (`colonslam info SEQ | head`): end quietly, like a shell tool.

    stdout is pointed at /dev/null so that the interpreter's final flush cannot raise again.
    """
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):  # no real file descriptor behind stdout (a test's capture)
        pass


def check_threads(threads: int | None) -> None:
    """A count torch accepts: at least 1, at most 4 threads per usable core (more only thrashes)."""
    if threads is None:
        return
    limit = 4 * usable_cores()
    if not 1 <= threads <= limit:
        raise ConfigError("--threads", f"must be between 1 and {limit} CPU threads ({usable_cores()} cores here), "
                                       f"got {short(threads)}")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    _tolerate_any_path()
    try:
        check_threads(args.threads)
        configure_threads(args.threads)
        handler = _resolve(args.entry)
        return int(handler(args) or 0)
    except ColonSLAMError as exc:
        message = one_line(str(exc))  # always one line, safe for a terminal
        print(f"colonslam {args.command}: error: {message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"colonslam {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        _silence_stdout()
        return 141


if __name__ == "__main__":
    sys.exit(main())
