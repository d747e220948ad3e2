"""The explorer following a live run, on a real viser server (port 0), driven through its methods.

After every decision of a replayed sequence the followed explorer shows what ``colonslam explore``
shows for the map saved at that point; freezing the view keeps it while the map grows; a mapping
side that dies leaves the last saved map on screen with a notice.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest
import viser
from live_fakes import PLACES, place_models, write_keyed_sequence

from colonslam.live import LiveOptions, run_live
from colonslam.live.folder import LiveFolder
from colonslam.topo.config import SLAMConfig
from colonslam_explorer.app import Explorer
from colonslam_explorer.data import load_explorer_data
from colonslam_explorer.facts import describe_decision
from colonslam_explorer.live import (
    LiveFollower,
    decision_markdown,
    health,
    reframe_needed,
    skipped_markdown,
    status_markdown,
)

CONFIG = SLAMConfig(mode="full")


@pytest.fixture()
def server():
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield server
    server.stop()


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    return write_keyed_sequence(tmp_path_factory.mktemp("live_explorer") / "seq")


def shown(ex) -> dict:
    """What a tab is shown of the map (everything but the 3D positions, compared apart)."""
    looks = {n: (look.visible, look.radius, look.color, look.text) for n, look in ex.graph.looks.items()
             if look.visible}
    return {"nodes": ex.view.nodes, "edges": ex.view.edges, "position": ex.view.position, "looks": looks,
            "facts": ex.panel.map_facts.content, "caption": ex.panel.replay_caption.content,
            "picker": tuple(ex.panel.node.options), "slider": (ex.panel.replay.value, ex.panel.replay.max),
            "edges_drawn": ex.graph.drawn_edges, "chain": ex.chain.k}


def replay(sequence, out, on_decision=None, stop=None, **options):
    scorer, matcher = place_models()
    return run_live(sequence, out, CONFIG, LiveOptions(**{"paced": False, **options}), scorer=scorer,
                    matcher=matcher, on_decision=on_decision, stop=stop)


def test_after_each_decision_the_followed_explorer_shows_what_explore_shows(sequence, server, tmp_path):
    follower = LiveFollower(server, LiveFolder(tmp_path / "live"))
    assert follower.explorer is None and "waiting" in follower.waiting_text.content
    compared, tabs = [], []

    def compare(decision, timing):
        assert follower.poll()  # the map just saved is found and shown
        if not tabs:
            tabs.append(follower.explorer.attach())  # a tab (drawn on the server's own GUI and scene)
        tab, panel = tabs[0], follower.panel_of(tabs[0])
        fresh_server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
        try:
            fresh = Explorer(fresh_server, load_explorer_data(tmp_path / "live" / "map")).attach()
            assert shown(tab) == shown(fresh)
            assert np.allclose(tab.positions, fresh.positions)
        finally:
            fresh_server.stop()
        assert tab.view.position == decision.node and tab.graph.position_marker.visible
        assert np.allclose(tab.graph.position_marker.position, tab.positions[decision.node])
        assert panel.joined.visible and np.allclose(panel.joined.position, tab.positions[decision.node])
        assert f"submap **{decision.submap}**" in panel.last.content and panel.follow_box.value
        compared.append(decision.submap)

    replay(sequence, tmp_path / "live", on_decision=compare)
    assert compared == list(range(len(PLACES)))
    follower.poll()
    assert "finished" in follower.panel_of(tabs[0]).headline.content and follower.notice is None
    assert follower.explorer.data.sequence.root == tmp_path / "live" / "sequence"


def test_each_tab_freezes_on_its_own_while_the_map_grows(sequence, server, tmp_path):
    follower = LiveFollower(server, LiveFolder(tmp_path / "live"))
    tabs, steps = [], []
    other = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)  # the second tab's own GUI and scene

    def act(decision, timing):
        follower.poll()
        if not tabs:
            tabs.extend([follower.explorer.attach(), follower.explorer.attach(other.gui, other.scene)])
        frozen, following = tabs
        if decision.submap == 2:
            follower.panel_of(frozen).set_follow(False)
            frozen.select(1)
        if decision.submap == 4:
            frozen.set_replay(2)  # browse back to the map after 2 submaps
            frozen.panel.replay.value = 2
        steps.append((frozen.view.k, following.view.k, follower.explorer.total_steps, frozen.selected))

    try:
        replay(sequence, tmp_path / "live", on_decision=act)
    finally:
        other.stop()
    assert steps[:3] == [(1, 1, 1, None), (2, 2, 2, None), (3, 3, 3, 1)]
    assert steps[3] == (3, 4, 4, 1)  # frozen: the map grew to 4 decisions, that tab stayed at 3
    assert all(k == 2 and selected == 1 for k, _, _, selected in steps[4:])  # browsing the past
    assert all(other == total for _, other, total, _ in steps)  # the other tab followed throughout
    frozen, following = tabs
    assert not follower.panel_of(frozen).joined.visible and follower.panel_of(following).joined.visible
    assert not follower.panel_of(frozen).follow_box.value
    follower.panel_of(frozen).set_follow(True)
    assert frozen.view.k == follower.explorer.total_steps == len(PLACES) and frozen.panel.replay.value == len(PLACES)
    assert frozen.selected is not None and 1 in frozen.view.nodes[frozen.selected]  # the selection followed
    assert follower.panel_of(frozen).follow_box.value and follower.panel_of(frozen).joined.visible


def test_moving_the_replay_slider_back_stops_following_and_to_the_end_follows_again(sequence, server, tmp_path):
    replay(sequence, tmp_path / "live")
    follower = LiveFollower(server, LiveFolder(tmp_path / "live"))
    follower.poll()
    tab = follower.explorer.attach()
    panel = follower.panel_of(tab)
    tab.panel.replay.value = 3
    tab._slider_changed()  # what a browser's slider move runs
    assert not panel.following and not panel.follow_box.value and tab.view.k == 3
    tab.panel.replay.value = len(PLACES)
    tab._slider_changed()
    assert panel.following and panel.follow_box.value


def test_when_the_mapping_side_dies_the_last_map_stays_with_a_notice(sequence, server, tmp_path):
    stop = threading.Event()
    replay(sequence, tmp_path / "live", stop=stop, paced=True, speed=50.0,
           on_decision=lambda d, t: stop.set() if d.submap == 4 else None)
    code = [None]
    follower = LiveFollower(server, LiveFolder(tmp_path / "live"), returncode=lambda: code[0])
    follower.poll()
    tab = follower.explorer.attach()
    assert follower.notice is None and len(follower.explorer.decisions) == 5
    (tmp_path / "live" / "live.json").write_text((tmp_path / "live" / "live.json").read_text()
                                                 .replace('"interrupted"', '"running"'))
    code[0] = -9  # killed while it said it was running
    follower.poll()
    assert follower.notice == "the mapping process was killed (signal 9)"
    headline = follower.panel_of(tab).headline.content
    assert "killed" in headline and "last saved map (5 submaps)" in headline
    assert len(follower.explorer.decisions) == 5 and tab.view.k == 5


def test_health_and_panel_texts():
    running = {"state": "running", "video_t": 1500.0, "duration_s": 1800.0, "decided": 7, "published": 8}
    assert health(running, None) == ("running", None)
    assert health({**running, "state": "finished"}, 0) == ("finished", None)
    assert health({**running, "state": "interrupted"}, 130) == ("interrupted", None)
    assert health(running, 1) == ("failed", "the mapping process ended with exit code 1")
    assert health(running, 0)[0] == "failed"
    assert health({**running, "state": "failed", "error": "x.png: cannot be read"}, None) == \
        ("failed", "the mapping stopped: x.png: cannot be read")
    text = status_markdown(running, "running", None, 7)
    assert "live" in text and "video 25:00.0 of 30:00.0" in text and "7 submaps decided (8 cut)" in text
    assert "showing the last saved map (6 submaps)" in status_markdown(running, "failed", "it broke", 6)
    frames = {"frames": {"read": 900, "usable": 400, "skipped": {"motion_blur": 20, "late": 120}}}
    assert skipped_markdown(frames) == ("frames: 900 read, 400 usable; skipped: 120 late, 20 motion blur "
                                        "(120 because the machine fell behind)")
    from colonslam.topo.map import Decision

    d = Decision(submap=12, node=3, new_node=False, trigger="network", score_l=0.97, lg_matches=40, elapsed_ms=2100)
    text = decision_markdown(d, {"lag_s": 3.4, "t_decided": 64.0, "t_end": 60.6})
    assert "submap **12** → **node 3**" in text and describe_decision(d) in text and "latency 2.1 s" in text
    assert "lag **3.4 s**" in text
    positions = np.array([[0.0, 0, 0], [1.0, 0, 0]])
    assert reframe_needed(None, positions) and not reframe_needed((np.zeros(3), 5.0), positions)
    assert reframe_needed((np.zeros(3), 1.0), positions)
