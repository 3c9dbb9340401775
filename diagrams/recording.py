"""Meshcat for a run: the live view it draws into, and recordings written as self-contained
HTML files that open offline."""

from __future__ import annotations

import logging
import math
import numbers
from pathlib import Path

from ccb.errors import ScenarioError
from ccb.io import atomic_write_text


def start_meshcat():
    """A Meshcat server on localhost (the first free port from 7000, chosen by Drake),
    without Drake's "listening" log line: whoever shows the view prints its `web_url()`,
    and a server that only makes a recording has nobody to tell."""
    from pydrake.geometry import Meshcat

    drake_log = logging.getLogger("drake")
    level = drake_log.level
    drake_log.setLevel(logging.WARNING)
    try:
        return Meshcat()
    finally:
        drake_log.setLevel(level)


def check_meshcat(meshcat) -> None:
    """A ScenarioError unless `meshcat` is a pydrake Meshcat or None."""
    from pydrake.geometry import Meshcat

    if meshcat is not None and not isinstance(meshcat, Meshcat):
        raise ScenarioError(
            f"meshcat must be a pydrake Meshcat or None, not {meshcat!r}: pass one from "
            "pydrake.geometry.StartMeshcat()"
        )


def check_live(meshcat, realtime_rate) -> float:
    """The Simulator's target realtime rate for a run shown in `meshcat` (both checked):
    `realtime_rate` if given, else 1.0 (real time) with a Meshcat and 0.0 (as fast as
    possible) without. A rate is simulated seconds per wall second; 0 means no pacing."""
    check_meshcat(meshcat)
    if realtime_rate is None:
        return 0.0 if meshcat is None else 1.0
    if (
        isinstance(realtime_rate, bool)
        or not isinstance(realtime_rate, numbers.Real)
        or not (math.isfinite(realtime_rate) and realtime_rate >= 0)
    ):
        raise ScenarioError(
            "the realtime rate must be a non-negative number (1.0: real time, 0: as fast as "
            f"possible), not {realtime_rate!r}"
        )
    return float(realtime_rate)


def viewer(meshcat, record):
    """The Meshcat a run draws into: the caller's live one, else a private one when the run
    is recorded, else None (no visualizer at all)."""
    return meshcat if meshcat is not None else start_meshcat() if record else None


def start_viewing(simulator, diagram, *, live: bool, record, realtime_rate: float):
    """Pace `simulator` at `realtime_rate` and, when `record`, start the diagram's
    visualizer recording, drawing every frame too when the view is `live`; returns the
    visualizer (None when the diagram has none). Call before `simulator.Initialize()`."""
    simulator.set_target_realtime_rate(realtime_rate)
    visualizer = find_visualizer(diagram)
    if visualizer is not None and record:
        visualizer.StartRecording(set_transforms_while_recording=live)
    return visualizer


def find_visualizer(diagram):
    """The diagram's MeshcatVisualizer, searching nested diagrams, or None."""
    from pydrake.geometry import MeshcatVisualizer
    from pydrake.systems.framework import Diagram

    for system in diagram.GetSystems():
        if isinstance(system, MeshcatVisualizer):
            return system
        if isinstance(system, Diagram) and (found := find_visualizer(system)) is not None:
            return found
    return None


def write_recording(meshcat, visualizer, path: str | Path) -> int:
    """Publish the visualizer's recording and write Meshcat's static HTML; returns bytes.
    In a live Meshcat the recording stays too, for its animation controls to replay."""
    visualizer.StopRecording()
    visualizer.PublishRecording()
    html = meshcat.StaticHtml()
    atomic_write_text(path, html)
    return len(html.encode())
