"""SUMO networks from generated layouts: plain-XML sources, built by netconvert, cached.

A ``SignalisedJunctionLayout`` (``map_sim.maps``) becomes SUMO's plain-XML inputs — nodes,
edges with sidewalks, crossings in the connection file, and a netconvert configuration that
carries the signal plan — and netconvert turns them into a ``.net.xml``, once per distinct
source: the build lives in a cache directory named by a hash of the sources and netconvert's
version, so a changed generator or a new SUMO never reuses a stale network.

Names: node ``C`` is the junction (a traffic light), ``L{i}`` the far end of leg ``i``; edge
``in{i}`` drives from ``L{i}`` to ``C``, ``out{i}`` back out. SUMO's frame: x east, y north,
metres; netconvert keeps it (``offset.disable-normalization``), so the junction stays at the
origin. netconvert is run as a program (the ``eclipse-sumo`` wheel ships it); nothing here
imports libsumo.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path
from xml.sax.saxutils import quoteattr

from map_sim.maps import SignalisedJunctionLayout, unit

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


def plain_xml(layout: SignalisedJunctionLayout) -> dict[str, str]:
    """netconvert's inputs for ``layout``: file name -> text (deterministic: a layout always
    gives the same bytes)."""
    nodes = [f'<node id="C" x="0.00" y="0.00" type="traffic_light" radius="{layout.corner_radius_m:.1f}"/>']
    edges, crossings = [], []
    for i, deg in enumerate(layout.leg_deg):
        x, y = unit(deg) * layout.leg_length_m
        nodes.append(f'<node id="L{i}" x="{x:.2f}" y="{y:.2f}" type="priority"/>')
        for eid, frm, to, lanes in ((f"in{i}", f"L{i}", "C", layout.lanes_in[i]), (f"out{i}", "C", f"L{i}", layout.lanes_out[i])):
            edges.append("<edge " + _attrs({
                "id": eid, "from": frm, "to": to, "numLanes": lanes, "speed": f"{layout.speed_limit_m_s:.2f}",
                "width": f"{layout.lane_width_m[i]:.2f}", "sidewalkWidth": f"{layout.sidewalk_width_m:.2f}",
            }) + "/>")
        if layout.crosswalk[i]:
            crossings.append(f'<crossing node="C" edges="in{i} out{i}" width="4.00"/>')
    config = {
        "input": {"node-files": "junction.nod.xml", "edge-files": "junction.edg.xml", "connection-files": "junction.con.xml"},
        "output": {"output-file": NET_FILE},
        "processing": {"no-turnarounds": "true", "offset.disable-normalization": "true"},
        "junctions": {"junctions.corner-detail": "5"},
        "tls_building": {
            "tls.default-type": "static",
            "tls.cycle.time": str(layout.cycle_s),
            "tls.yellow.time": str(layout.yellow_s),
            "tls.left-green.time": str(layout.left_green_s),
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
        "junction.edg.xml": doc("edges", edges),
        "junction.con.xml": doc("connections", crossings),
        "junction.netccfg": "\n".join(netccfg) + "\n",
    }


def cache_root() -> Path:
    """Where built networks are kept: ``$MAP_SIM_CACHE/sumo-networks``, by default under
    ``~/.cache/map-sim``."""
    base = os.environ.get(CACHE_ENV) or Path.home() / ".cache" / "map-sim"
    return Path(base) / "sumo-networks"


def _netconvert_version(binary: str) -> str:
    out = subprocess.run([binary, "--version"], capture_output=True, text=True, check=True).stdout
    return out.splitlines()[0].strip()


def build_network(layout: SignalisedJunctionLayout, cache: Path | None = None) -> Path:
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

