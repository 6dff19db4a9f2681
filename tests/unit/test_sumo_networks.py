"""Generated SUMO junctions: layouts, plain-XML sources, netconvert builds and their cache."""

import subprocess

import numpy as np
import pytest
import sumolib

from map_sim.backends import sumo_networks
from map_sim.backends.sumo_networks import build_network, leg_edges, plain_xml
from map_sim.maps import draw_signalised_arterial, draw_signalised_junction, single_junction


def test_layouts_are_seeded_and_vary_in_what_a_map_reader_must_read():
    layouts = [draw_signalised_junction(m) for m in range(60)]
    assert draw_signalised_junction(7) == layouts[7]
    assert {layout.legs for layout in layouts} == {3, 4}
    assert set(sum((layout.lanes_in for layout in layouts), ())) == {1, 2, 3}
    widths = np.concatenate([layout.lane_width_m for layout in layouts])
    assert 3.0 <= widths.min() and widths.max() <= 3.8 and np.ptp(widths) > 0.5
    assert {c for layout in layouts for c in layout.crosswalk} == {True, False}
    assert len({layout.cycle_s for layout in layouts}) > 10


def test_sources_are_deterministic_and_name_what_the_layout_says():
    layout = draw_signalised_junction(3)
    assert plain_xml(layout) == plain_xml(draw_signalised_junction(3))
    assert plain_xml(layout) != plain_xml(draw_signalised_junction(4))
    edges = plain_xml(layout)["junction.edg.xml"]
    assert edges.count("<edge ") == 2 * layout.legs
    assert f'<tls.cycle.time value="{layout.cycle_s}"/>' in plain_xml(layout)["junction.netccfg"]


@pytest.mark.parametrize("map_id", [2, 3])  # a T junction and a 4-way one
def test_the_built_network_is_the_layout(map_id, tmp_path):
    layout = draw_signalised_junction(map_id)
    net = sumolib.net.readNet(str(build_network(layout, tmp_path)), withPedestrianConnections=True)
    centre = net.getNode("C0")
    assert centre.getType() == "traffic_light" and centre.getCoord() == (0.0, 0.0)  # not shifted
    assert len(net.getTrafficLights()) == 1
    edges = leg_edges(single_junction(layout))
    for i in range(layout.legs):
        far = np.array(net.getNode(f"L0.{i}").getCoord())
        assert np.allclose(far, layout.leg_length_m * np.array([np.cos(np.radians(layout.leg_deg[i])), np.sin(np.radians(layout.leg_deg[i]))]), atol=0.01)
        incoming = net.getEdge(edges[(0, i)][0])
        driving = [lane for lane in incoming.getLanes() if lane.allows("passenger")]
        walking = [lane for lane in incoming.getLanes() if lane.allows("pedestrian")]
        assert len(driving) == layout.lanes_in[i] and len(walking) == 1
        assert all(lane.getWidth() == pytest.approx(layout.lane_width_m[i]) for lane in driving)
        # every other leg can be reached from every approach: left, straight and right routes exist
        reached = {edge.getID() for edge in incoming.getOutgoing() if edge.getFunction() != "walkingarea"}
        assert reached == {edges[(0, j)][1] for j in range(layout.legs) if j != i}
    crossings = [e for e in net.getEdges(withInternal=True) if e.getFunction() == "crossing"]
    assert len(crossings) == sum(layout.crosswalk)


def test_a_network_is_built_once_and_a_changed_source_builds_another(tmp_path, monkeypatch):
    layout = draw_signalised_junction(5)
    first = build_network(layout, tmp_path)
    runs = []
    real_run = subprocess.run
    monkeypatch.setattr(sumo_networks.subprocess, "run", lambda cmd, **kw: runs.append(cmd) or real_run(cmd, **kw))
    assert build_network(layout, tmp_path) == first
    assert all("--version" in cmd for cmd in runs)  # only the version probe, no second build
    other = build_network(draw_signalised_junction(6), tmp_path)
    assert other != first and other.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([first.parent.name, other.parent.name])  # no scratch left


def test_a_failed_build_names_the_map_and_leaves_nothing_behind(tmp_path, monkeypatch):
    layout = draw_signalised_junction(5)
    broken = dict(plain_xml(layout), **{"junction.edg.xml": "<edges><edge id='x' from='nowhere' to='C0'/></edges>"})
    monkeypatch.setattr(sumo_networks, "plain_xml", lambda _: broken)
    with pytest.raises(RuntimeError, match="netconvert failed on map 5"):
        build_network(layout, tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_arterials_are_seeded_rows_of_junctions_joined_by_shared_roads():
    layouts = [draw_signalised_arterial(m) for m in range(40)]
    assert draw_signalised_arterial(7) == layouts[7]
    assert {len(a.junctions) for a in layouts} == {2, 3}
    assert {j.legs for a in layouts for j in a.junctions} == {3, 4}
    assert {o for a in layouts for o in a.offset[1:]} == {"", "quarter", "half"} and all(a.offset[0] == "" for a in layouts)
    for a in layouts:
        assert all(90.0 <= s <= 150.0 for s in a.spacing_m)
        assert a.junctions[0].leg_deg[a.entry_leg] == 180.0
        assert len({(j.cycle_s, j.yellow_s, j.left_green_s) for j in a.junctions}) == 1  # one plan
        for west, east in zip(a.junctions[:-1], a.junctions[1:]):
            e, w = west.leg_deg.index(0.0), east.leg_deg.index(180.0)
            # the road between them: k's lanes out east are k+1's lanes in from the west
            assert (west.lanes_out[e], west.lanes_in[e], west.lane_width_m[e]) == (east.lanes_in[w], east.lanes_out[w], east.lane_width_m[w])


def test_an_arterial_network_has_its_junctions_in_a_row_and_one_edge_each_way_between(tmp_path):
    layout = next(a for a in map(draw_signalised_arterial, range(40)) if len(a.junctions) == 3)
    net = sumolib.net.readNet(str(build_network(layout, tmp_path)), withPedestrianConnections=True)
    assert len(net.getTrafficLights()) == 3
    for k, x in enumerate(layout.centres_x):
        assert np.allclose(net.getNode(f"C{k}").getCoord(), (x, 0.0))
    for k in range(2):
        there, back = net.getEdge(f"C{k}-C{k + 1}"), net.getEdge(f"C{k + 1}-C{k}")
        assert len([lane for lane in there.getLanes() if lane.allows("passenger")]) == layout.junctions[k + 1].lanes_in[layout.junctions[k + 1].leg_deg.index(180.0)]
        assert back.getToNode().getID() == f"C{k}"
    netccfg = plain_xml(layout)["junction.netccfg"]
    for kind in ("quarter", "half"):
        named = [f"C{k}" for k, o in enumerate(layout.offset) if o == kind]
        assert (f"tls.{kind}-offset" in netccfg) == bool(named)
