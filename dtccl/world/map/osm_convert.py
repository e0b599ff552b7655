"""An OpenStreetMap extract to a SUMO network, by the ``netconvert`` of the eclipse-sumo wheel.

``netconvert`` reads the extract (``--osm-files``) and writes the network with its public
transport: the bus stops (``--ptstop-output``) and the bus lines of the extract's route
relations with their stops (``--ptline-output``), which ``dtccl routes add --line`` reads.
The options are fixed here, so the same extract gives the same network.
"""

from __future__ import annotations

import gzip
import re
import subprocess
from dataclasses import dataclass
from pathlib import Path

from dtccl.errors import UserFacingError

NETCONVERT_OPTIONS = (
    "--geometry.remove",  # simplify geometry (keeps the shape; fewer, longer segments)
    "--roundabouts.guess",
    "--ramps.guess",
    "--junctions.join",  # OSM draws a junction as many nodes: one SUMO junction
    "--tls.guess-signals",
    "--tls.discard-simple",
    "--tls.join",
    "--output.street-names",
    "--ptline-clean-up",  # drop lines whose stops are not on the network
    "--no-turnarounds",
)


class OsmConvertError(UserFacingError, ValueError):
    """netconvert could not turn the extract into a network (its message is kept)."""


@dataclass(frozen=True)
class Converted:
    net: Path
    stops: Path
    lines: Path


def netconvert_binary() -> Path:
    """``bin/netconvert`` of the installed eclipse-sumo wheel."""
    from dtccl.world.map.sumo_wheel import sumo_game_dir

    exe = sumo_game_dir().parent.parent / "bin" / "netconvert"
    if not exe.is_file():
        raise FileNotFoundError(f"{exe}: the eclipse-sumo wheel ships no netconvert")
    return exe


def convert_osm(osm: Path, out_dir: Path, name: str, timeout: float = 600.0) -> Converted:
    """Convert ``osm`` into ``out_dir/NAME.net.xml.gz`` with its stops and ptlines."""
    out = Converted(
        out_dir / f"{name}.net.xml",
        out_dir / f"{name}.stops.xml",
        out_dir / f"{name}.ptlines.xml",
    )
    cmd = [
        str(netconvert_binary()),
        "--osm-files",
        str(osm),
        "--output-file",
        str(out.net),
        "--ptstop-output",
        str(out.stops),
        "--ptline-output",
        str(out.lines),
        *NETCONVERT_OPTIONS,
    ]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)
    if done.returncode != 0 or not out.net.is_file():
        lines = [x for x in done.stderr.splitlines() if x.startswith("Error")] or [
            done.stderr.strip().splitlines()[-1] if done.stderr.strip() else "no output"
        ]
        raise OsmConvertError(f"{osm}: netconvert failed: {lines[0]}")
    if not out.stops.is_file():
        out.stops.write_text("<additional/>\n")
    if not out.lines.is_file():
        out.lines.write_text("<ptLines/>\n")
    for path in (out.net, out.stops, out.lines):
        _strip_header(path)
    return _gzipped(out)


_HEADER = re.compile(r"<!-- generated on .*?-->\s*", re.DOTALL)


def _strip_header(path: Path) -> None:
    """Drop netconvert's header comment (the date and the temporary paths it ran with), so
    that the same extract gives the same bytes, hence the same network digest."""
    text = path.read_text(encoding="utf-8")
    path.write_text(_HEADER.sub("", text, count=1), encoding="utf-8")


def _gzipped(out: Converted) -> Converted:
    """The network gzipped without a timestamp (reproducible bytes)."""
    gz = out.net.with_name(out.net.name + ".gz")
    with open(out.net, "rb") as fin, gzip.GzipFile(gz, "wb", mtime=0) as fout:
        fout.write(fin.read())
    out.net.unlink()
    return Converted(gz, out.stops, out.lines)


__all__ = ["Converted", "OsmConvertError", "convert_osm", "netconvert_binary"]
