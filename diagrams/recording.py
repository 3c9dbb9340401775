"""Meshcat recordings written as self-contained HTML files that open offline."""

from __future__ import annotations

from pathlib import Path

from ccb.io import atomic_write_text


def start_meshcat():
    """A Meshcat server on localhost (port chosen by Drake)."""
    from pydrake.geometry import Meshcat

    return Meshcat()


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
    """Publish the visualizer's recording and write Meshcat's static HTML; returns bytes."""
    visualizer.StopRecording()
    visualizer.PublishRecording()
    html = meshcat.StaticHtml()
    atomic_write_text(path, html)
    return len(html.encode())
