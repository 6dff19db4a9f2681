"""SUMO networks from generated layouts: plain-XML sources, built by netconvert, cached.

A ``SignalisedNetworkLayout`` (``map_sim.maps``: one junction, or several along an arterial)
becomes SUMO's plain-XML inputs — nodes, edges with sidewalks, crossings in the connection
file, and a netconvert configuration that carries the signal plan — and netconvert turns them
into a ``.net.xml``, once per distinct source: the build lives in a cache directory named by a
hash of the sources and netconvert's version, so a changed generator or a new SUMO never
reuses a stale network.

Names: node ``C{k}`` is junction k (a traffic light of the same id), ``L{k}.{i}`` the far end
of leg i of junction k where that leg ends the network; an edge is named ``FROM-TO`` by its
nodes (``L0.3-C0``, ``C0-C1``), so the road between two junctions is one edge each way.
SUMO's frame: x east, y north, metres; netconvert keeps it (``offset.disable-normalization``),
so junction 0 stays at the origin. netconvert is run as a program (the ``eclipse-sumo`` wheel
ships it); nothing here imports libsumo.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from functools import lru_cache
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from map_sim.maps import SignalisedJunctionLayout, SignalisedNetworkLayout, single_junction, unit

NET_FILE = "junction.net.xml"
CACHE_ENV = "MAP_SIM_CACHE"


def netconvert_binary() -> str:
    """Path of the netconvert that the ``eclipse-sumo`` wheel installs."""
    import sumo  # the wheel's data package: SUMO_HOME and the binaries, no libsumo

    path = Path(sumo.SUMO_HOME) / "bin" / "netconvert"
    if not path.exists():
        raise RuntimeError(f"netconvert not found at {path}: reinstall eclipse-sumo")
    return str(path)


def _attrs(values: dict[str, object]) -> str:
    return " ".join(f"{k}={quoteattr(str(v))}" for k, v in values.items())


def as_network(layout: SignalisedJunctionLayout | SignalisedNetworkLayout) -> SignalisedNetworkLayout:
    return single_junction(layout) if isinstance(layout, SignalisedJunctionLayout) else layout


def leg_nodes(layout: SignalisedNetworkLayout) -> dict[tuple[int, int], str]:
    """(junction k, leg i) -> the node at the leg's other end: the neighbouring junction on an
    arterial leg between two junctions, else the leg's own end node."""
    out = {}
    last = len(layout.junctions) - 1
    for k, junction in enumerate(layout.junctions):
        for i, deg in enumerate(junction.leg_deg):
            if last and deg == 0.0 and k < last:
                out[(k, i)] = f"C{k + 1}"
            elif last and deg == 180.0 and k > 0:
                out[(k, i)] = f"C{k - 1}"
            else:
                out[(k, i)] = f"L{k}.{i}"
    return out


def leg_edges(layout: SignalisedNetworkLayout) -> dict[tuple[int, int], tuple[str, str]]:
    """(junction k, leg i) -> (the edge driving into junction k on that leg, the edge out)."""
    return {(k, i): (f"{other}-C{k}", f"C{k}-{other}") for (k, i), other in leg_nodes(layout).items()}


def plain_xml(layout: SignalisedJunctionLayout | SignalisedNetworkLayout) -> dict[str, str]:
    """netconvert's inputs for ``layout``: file name -> text (deterministic: a layout always
    gives the same bytes)."""
    layout = as_network(layout)
    first = layout.junctions[0]
    nodes, edges, crossings = [], {}, []
    others, ids = leg_nodes(layout), leg_edges(layout)
    for k, (junction, x0) in enumerate(zip(layout.junctions, layout.centres_x)):
        nodes.append(f'<node id="C{k}" x="{x0:.2f}" y="0.00" type="traffic_light" radius="{junction.corner_radius_m:.1f}"/>')
        for i, deg in enumerate(junction.leg_deg):
            if others[(k, i)].startswith("L"):
                x, y = np.array([x0, 0.0]) + unit(deg) * junction.leg_length_m
                nodes.append(f'<node id="{others[(k, i)]}" x="{x:.2f}" y="{y:.2f}" type="priority"/>')
            into, away = ids[(k, i)]
            for eid, frm, to, lanes in ((into, others[(k, i)], f"C{k}", junction.lanes_in[i]), (away, f"C{k}", others[(k, i)], junction.lanes_out[i])):
                edges[eid] = "<edge " + _attrs({
                    "id": eid, "from": frm, "to": to, "numLanes": lanes, "speed": f"{junction.speed_limit_m_s:.2f}",
                    "width": f"{junction.lane_width_m[i]:.2f}", "sidewalkWidth": f"{junction.sidewalk_width_m:.2f}",
                }) + "/>"
            if junction.crosswalk[i]:
                crossings.append(f'<crossing node="C{k}" edges="{into} {away}" width="4.00"/>')
    offsets = {
        f"tls.{kind}-offset": ",".join(f"C{k}" for k, o in enumerate(layout.offset) if o == kind) for kind in ("quarter", "half")
    }
    config = {
        "input": {"node-files": "junction.nod.xml", "edge-files": "junction.edg.xml", "connection-files": "junction.con.xml"},
        "output": {"output-file": NET_FILE},
        "processing": {"no-turnarounds": "true", "offset.disable-normalization": "true"},
        # 20 points per junction lane (netconvert's default 5 made a right turn four chords
        # meeting at up to 39°, a corner no car follows)
        "junctions": {"junctions.corner-detail": "5", "junctions.internal-link-detail": "20"},
        "tls_building": {
            "tls.default-type": "static",
            "tls.cycle.time": str(first.cycle_s),
            "tls.yellow.time": str(first.yellow_s),
            "tls.left-green.time": str(first.left_green_s),
            **{k: v for k, v in offsets.items() if v},
        },
        "report": {"verbose": "false", "no-warnings": "true"},
    }
    netccfg = ["<configuration>"]
    for section, options in config.items():
        netccfg.append(f"    <{section}>")
        netccfg += [f"        <{k} value={quoteattr(v)}/>" for k, v in options.items()]
        netccfg.append(f"    </{section}>")
    netccfg.append("</configuration>")

    def doc(root: str, lines: list[str]) -> str:
        return f"<{root}>\n" + "".join(f"    {line}\n" for line in lines) + f"</{root}>\n"

    return {
        "junction.nod.xml": doc("nodes", nodes),
        "junction.edg.xml": doc("edges", list(edges.values())),
        "junction.con.xml": doc("connections", crossings),
        "junction.netccfg": "\n".join(netccfg) + "\n",
    }


def cache_root() -> Path:
    """Where built networks are kept: ``$MAP_SIM_CACHE/sumo-networks``, by default under
    ``~/.cache/map-sim``."""
    base = os.environ.get(CACHE_ENV) or Path.home() / ".cache" / "map-sim"
    return Path(base) / "sumo-networks"


@lru_cache(maxsize=None)  # a subprocess per call: ~0.14 s, paid once per binary and process
def _netconvert_version(binary: str) -> str:
    out = subprocess.run([binary, "--version"], capture_output=True, text=True, check=True).stdout
    return out.splitlines()[0].strip()


def build_network(layout: SignalisedJunctionLayout | SignalisedNetworkLayout, cache: Path | None = None) -> Path:
    """The ``.net.xml`` of ``layout``, built by netconvert on first use and reused after:
    ``cache/<hash of sources and netconvert version>/junction.net.xml``. The build happens in
    a scratch directory renamed into place, so an interrupted build never leaves a partial
    network behind and concurrent workers never read one."""
    binary = netconvert_binary()
    sources = plain_xml(layout)
    digest = hashlib.sha256(_netconvert_version(binary).encode())
    for name in sorted(sources):
        digest.update(name.encode() + b"\0" + sources[name].encode() + b"\0")
    target = (cache or cache_root()) / digest.hexdigest()[:20]
    if (target / NET_FILE).exists():
        return target / NET_FILE
    target.parent.mkdir(parents=True, exist_ok=True)
    scratch = Path(tempfile.mkdtemp(prefix=".build-", dir=target.parent))
    try:
        for name, text in sources.items():
            (scratch / name).write_text(text)
        done = subprocess.run([binary, "-c", "junction.netccfg"], cwd=scratch, capture_output=True, text=True)
        if done.returncode != 0:
            raise RuntimeError(f"netconvert failed on map {layout.map_id}: {done.stderr.strip().splitlines()[-1:]}")
        try:
            scratch.rename(target)
        except OSError:  # another worker built the same network first: keep theirs
            pass
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    return target / NET_FILE

