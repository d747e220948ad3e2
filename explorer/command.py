"""``colonslam explore`` and ``colonslam export``: parse nothing, decide nothing, call the explorer."""

from __future__ import annotations

import getpass
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from colonslam.errors import ConfigError, MapError
from colonslam.io.atomic import atomic_write_bytes
from colonslam.io.paths import check_output_file, check_output_folder
from colonslam.io.ply import decode_points_ply
from colonslam.register.store import read_registration
from colonslam_explorer.access import AccessPolicy, choose_token, is_loopback, is_wildcard, server_url, url_host
from colonslam_explorer.annotate import LabelStore, check_annotatable, check_writable
from colonslam_explorer.corrector import check_output, default_output
from colonslam_explorer.data import ExplorerData, load_explorer_data
from colonslam_explorer.export import check_node, export_filename, export_registration, node_ply_bytes
from colonslam_explorer.followup import FollowUp, load_followup


def check_bindable(host: str, port: int) -> None:
    """Fail clearly before viser does: it retries 1000 ports and then hangs on a bad host."""
    if not 0 <= port <= 65535:
        raise ConfigError(None, f"--port must be between 0 and 65535, got {port}")
    try:
        infos = socket.getaddrinfo(host, 0, type=socket.SOCK_STREAM)
        with socket.socket(infos[0][0], socket.SOCK_STREAM) as probe:
            probe.bind((host, 0))
    except (OSError, UnicodeError) as exc:  # UnicodeError: a name the resolver cannot encode ('a..b')
        raise ConfigError(None, f"cannot listen on host {host!r} ({getattr(exc, 'strerror', None) or exc})") from None


def listening_on(host: str, port: int) -> str:
    """A readable address: '[::]:8080 (every IPv6 interface)', not ':::8080'."""
    if host == "::":
        return f"[::]:{port} (every IPv6 interface of this machine)"
    if host == "0.0.0.0":
        return f"0.0.0.0:{port} (every IPv4 interface of this machine)"
    return f"{url_host(host)}:{port}"


def safety_notice(host: str, port: int) -> tuple[str, bool]:
    """(message, is_warning): what the user must know about who can open the page."""
    if is_loopback(host):
        return (f"listening on {listening_on(host, port)} only: just this machine can open it "
                f"(--host 0.0.0.0 would expose it to the network)"), False
    return (f"WARNING: listening on {listening_on(host, port)}: anyone who can reach this machine and has "
            f"the URL with its token can open the explorer and see this patient's images. Use it only on "
            f"a trusted network."), True


def machine_names() -> tuple[str, ...]:
    names = {socket.gethostname(), socket.getfqdn()}
    return tuple(sorted(n for n in names if n))


@dataclass
class Session:
    """Everything checked before serving: a bad option or file fails here, never at a click."""

    data: ExplorerData
    map_dir: Path
    who: str
    store: LabelStore | None = None
    corrections_out: Path | None = None
    followup: FollowUp | None = None


def prepare(args) -> Session:
    map_dir = Path(args.map)
    map_dir = map_dir if map_dir.is_dir() or not map_dir.suffix else map_dir.parent
    annotate, correct = getattr(args, "annotate", False), getattr(args, "correct", False)
    if annotate and not args.labels:
        raise ConfigError(None, "--annotate needs --labels FILE: the labels.txt to write (created if missing)")
    if getattr(args, "corrections_out", None) and not correct:
        raise ConfigError(None, "--corrections-out goes with --correct")
    data = load_explorer_data(args.map, None if annotate else args.labels)
    who = getattr(args, "user", None) or _login_name()
    session = Session(data=data, map_dir=map_dir, who=who)
    if annotate:
        labels_path = Path(args.labels)
        check_writable(labels_path)
        check_annotatable(labels_path)
        session.store = LabelStore(labels_path, len(data.sequence))
        annotations = session.store.load()
        data.labels, data.labels_source = annotations.labels(), labels_path
    if correct:
        out = Path(args.corrections_out) if args.corrections_out else default_output(map_dir, data.tmap)
        check_output(out, map_dir, data.tmap)
        session.corrections_out = out
    if getattr(args, "localization", None):
        session.followup = load_followup(args.localization, map_dir, len(data.tmap.nodes))
    return session


def _login_name() -> str:
    try:
        return getpass.getuser()
    except (KeyError, OSError):
        return "unknown"


def _stoppable_by_interrupt() -> None:
    """A script that starts the explorer as a background job (`colonslam explore MAP &`) hands it
    SIGINT ignored, so Ctrl+C / `kill -INT` would never stop it; restore Python's default."""
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)


def explore_command(args) -> int:
    _stoppable_by_interrupt()
    session = prepare(args)
    check_bindable(args.host, args.port)
    token = choose_token(getattr(args, "token", None))
    policy = AccessPolicy(token=token, bind_host=args.host, extra_hosts=tuple(getattr(args, "allow_host", None) or ()),
                          machine_names=machine_names())

    from colonslam_explorer.server import open_server  # only now: loading the map must fail fast

    server = open_server(args.host, args.port, policy)
    annotator = None
    try:
        _, annotator = serve_session(server, session)
        port = server.get_port()
        for line in session_lines(session):
            print(f"colonslam explore: {line}")
        notice, warning = safety_notice(args.host, port)
        print(f"colonslam explore: {notice}", file=sys.stderr if warning else sys.stdout)
        if port != args.port and args.port != 0:
            print(f"colonslam explore: port {args.port} was busy, using {port}")
        elsewhere = ""
        if not is_loopback(args.host):
            name = args.host if not is_wildcard(args.host) else socket.gethostname()
            elsewhere = f"\ncolonslam explore: from another computer: {server_url(name, port, token)}"
        print(f"colonslam explore: open {server_url(args.host, port, token)}  (Ctrl+C to stop){elsewhere}",
              flush=True)
        threading.Event().wait()
    finally:
        if annotator is not None:
            annotator.stop()
        server.stop()
    return 0


def serve_session(server, session: Session):
    """The explorer and the extensions the options asked for, on ``server``: (explorer, annotator)."""
    from colonslam_explorer.annotator import Annotator
    from colonslam_explorer.app import Explorer
    from colonslam_explorer.corrector import Corrector
    from colonslam_explorer.followup import FollowUpOverlay

    explorer = Explorer(server, session.data, labelled=session.store.load().labelled if session.store else None)
    annotator = Annotator(explorer, session.store, session.who) if session.store is not None else None
    if session.corrections_out is not None:
        Corrector(explorer, session.map_dir, session.corrections_out, session.who)
    if session.followup is not None:
        FollowUpOverlay(explorer, session.followup)
    return explorer, annotator


def session_lines(session: Session) -> list[str]:
    data, tmap = session.data, session.data.tmap
    lines = [f"{len(tmap.nodes)} nodes, {tmap.num_submaps} submaps, {len(tmap.edges)} edges from {data.sequence.root}"
             + (f" ({len(tmap.corrections)} corrections)" if tmap.corrections else "")]
    if session.store is not None:
        a = session.store.load()
        lines.append(f"annotating as {session.who}: labels written to {session.store.path} after every click "
                     f"({len(a.labelled)} of {len(data.sequence)} submaps labelled so far)")
    elif data.labels is not None:
        lines.append(f"correctness from {data.labels_source}")
    else:
        lines.append("no ground truth (pass --labels FILE to colour by correctness, add --annotate to label)")
    if session.corrections_out is not None:
        lines.append(f"correcting as {session.who}: each correction saved to {session.corrections_out} "
                     f"(a new map version; {session.map_dir} is never changed)")
    if session.followup is not None:
        f = session.followup
        localized = sum(1 for d in f.decisions if d.node is not None)
        lines.append(f"second exploration {f.sequence_name}: {localized} of {len(f.decisions)} submaps localized")
    return lines


def export_command(args) -> int:
    if (args.node is None) == (args.all is None):
        raise ConfigError(None, "give either --node N --out FILE.ply or --all DIR")
    if args.node is not None and not args.out:
        raise ConfigError(None, "--node needs --out FILE.ply")
    map_dir = Path(args.map) if Path(args.map).is_dir() else Path(args.map).parent
    if args.node is not None:
        check_output_file(args.out, not_inside=[map_dir], replaces=(".ply",))
    else:
        check_output_folder(args.all)
    data = load_explorer_data(args.map)
    tmap, sequence = data.tmap, data.sequence
    frame = getattr(args, "frame", "node") or "node"
    registrations = read_registration(map_dir) if frame == "node" else {}
    where = Path(args.map)
    if args.node is not None:
        members = check_node(tmap, args.node, where)
        registration, note = export_registration(registrations, members, frame)
        data_bytes = node_ply_bytes(sequence, members, args.colors, registration)
        count = _point_count(data_bytes)
        if not count:
            raise MapError(where, f"node {args.node} has no 3D points{_in_frame(registration)} "
                                  f"(its submaps have no points.ply{_or_unregistered(registration)})")
        atomic_write_bytes(args.out, data_bytes)
        print(f"colonslam export: node {args.node}: {count} points from {_used(registration, members)} submaps"
              f"{_in_frame(registration)} -> {args.out}")
        if note:
            print(f"colonslam export: node {args.node}: {note}")
        return 0
    folder = Path(args.all)
    if folder.exists() and not folder.is_dir():
        raise ConfigError(folder, "--all needs a folder, and this is a file")
    written, empty, own_frame = 0, [], []
    for node, members in enumerate(tmap.nodes):
        registration, note = export_registration(registrations, members, frame)
        if note:
            own_frame.append(node)
        data_bytes = node_ply_bytes(sequence, members, args.colors, registration)
        if not _point_count(data_bytes):
            empty.append(node)
            continue
        atomic_write_bytes(folder / export_filename(node), data_bytes)
        written += 1
    print(f"colonslam export: {written} node PLY files -> {folder}")
    if empty:
        print(f"colonslam export: skipped {len(empty)} node(s) without 3D points: {_listed(empty)}")
    if own_frame:
        print(f"colonslam export: {len(own_frame)} node(s) of several submaps have no registration, written in each "
              f"submap's own frame (run 'colonslam register MAP'): {_listed(own_frame)}")
    return 0


def _point_count(data: bytes) -> int:
    return len(decode_points_ply(data)[0])


def _in_frame(registration) -> str:
    return f" in the node frame (submap {registration.reference}'s)" if registration is not None else ""


def _or_unregistered(registration) -> str:
    return ", or none of them is registered" if registration is not None else ""


def _used(registration, members: list[int]) -> str:
    if registration is None:
        return str(len(members))
    return f"{len(registration.registered)} of {len(members)} (the others are not registered: --frame submap has them)" \
        if len(registration.registered) < len(members) else str(len(members))


def _listed(nodes: list[int]) -> str:
    return f"{', '.join(map(str, nodes[:20]))}{' ...' if len(nodes) > 20 else ''}"


def snapshot_command(args) -> int:
    from colonslam_explorer.snapshot import write_snapshot

    if not args.max_mb > 0:
        raise ConfigError(None, f"--max-mb must be > 0, got {args.max_mb}")
    if not 0 <= args.thumbs <= 12:
        raise ConfigError(None, f"--thumbs must be between 0 and 12, got {args.thumbs}")
    out = Path(args.out)
    if out.is_dir():
        raise ConfigError(out, "is a folder; --out names the HTML file to write")
    map_dir = Path(args.map) if Path(args.map).is_dir() else Path(args.map).parent
    check_output_file(out, not_inside=[map_dir], replaces=(".html", ".htm"))
    data = load_explorer_data(args.map, args.labels)
    report = write_snapshot(data, out, int(args.max_mb * 1e6), args.thumbs)
    print(f"colonslam snapshot: {report.line()}")
    print("colonslam snapshot: the file holds patient images: share it only as you would share them")
    return 0


# ------------------------------------------------------------------------------ colonslam live
def live_command(args) -> int:
    """Map the input in a mapping process (``colonslam live ... --no-explorer``) and follow it here.

    The mapping side runs in a process of its own: a crash of either side leaves the other's work
    intact (the map on disk is whole after every decision; the explorer keeps serving the last one).
    """
    from colonslam.commands.live import headless_command, live_settings, worker_argv
    from colonslam.live.run import check_live

    if args.no_explorer:
        return headless_command(args)
    _stoppable_by_interrupt()
    config, options = live_settings(args)
    check_live(args.input, args.out, config, options)  # refusals now, before a process or a port
    check_bindable(args.host, args.port)
    token = choose_token(getattr(args, "token", None))
    policy = AccessPolicy(token=token, bind_host=args.host, extra_hosts=tuple(args.allow_host or ()),
                          machine_names=machine_names())

    from colonslam_explorer.live import serve_live
    from colonslam_explorer.server import open_server

    server = open_server(args.host, args.port, policy)
    worker = subprocess.Popen([sys.executable, "-m", "colonslam.cli", *worker_argv(args)], start_new_session=True)
    follower = None
    try:
        follower = serve_live(server, Path(args.out), worker.poll)
        port = server.get_port()
        notice, warning = safety_notice(args.host, port)
        print(f"colonslam live: {notice}", file=sys.stderr if warning else sys.stdout)
        if port != args.port and args.port != 0:
            print(f"colonslam live: port {args.port} was busy, using {port}")
        print(f"colonslam live: open {server_url(args.host, port, token)}  (the map appears with the first "
              f"submap; Ctrl+C to stop)", flush=True)
        return _serve_until_interrupted(worker, follower)
    except KeyboardInterrupt:
        _stop_worker(worker)
        done = follower is not None and (follower.poll() or True) and follower.state == "finished"
        print(f"colonslam live: stopped; {args.out} holds " + ("the map of the whole input" if done else
              "a valid sequence and the map of every decided submap (rerun with --resume to continue)"),
              file=sys.stderr)
        return 130
    finally:
        if follower is not None:
            follower.stop()
        if worker.poll() is None:
            _stop_worker(worker)
        server.stop()


def _serve_until_interrupted(worker: subprocess.Popen, follower) -> int:
    announced = False
    while True:
        code = worker.poll()
        if code is not None and not announced:
            announced = True
            follower.poll()
            if code != 0 and follower.explorer is None:
                return code  # refused before the first map: the mapping process said why
            print(f"colonslam live: {follower.notice or 'the whole input is mapped'}; still serving the map "
                  f"(Ctrl+C to stop)", flush=True)
        time.sleep(0.5)


def _stop_worker(worker: subprocess.Popen, grace_s: float = 60.0) -> None:
    """Ask the mapping process to stop after the decision in progress; kill it only if it hangs."""
    if worker.poll() is not None:
        return
    worker.send_signal(signal.SIGINT)
    try:
        worker.wait(grace_s)
    except subprocess.TimeoutExpired:
        worker.kill()
        worker.wait()
