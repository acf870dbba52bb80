"""The editor's model: a scene document that edits change, with undo and redo.

The document is the scene file itself, parsed by tomlkit, so a saved file keeps its comments,
key order and formatting; every edit goes through :func:`renderer.scene.scene_from_dict`, the
validation every command applies, and an edit that makes the scene invalid is refused (the
document stays as it was, the reason is returned). The renderer never sees the editor: it
draws the :class:`~renderer.scene.Scene` that :meth:`SceneEditor.scene` gives.

>>> editor = SceneEditor('name = "s"\\n# the phantom\\n[volume]\\nphantom = "shells"\\n', None)
>>> editor.rotate(30, 0) is None, editor.scene().azimuth
(True, 30.0)
>>> editor.undo(), editor.scene().azimuth
(True, 0.0)
>>> "# the phantom" in editor.text()
True
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import tomlkit
from tomlkit.items import Table

from renderer.scene import Scene, scene_from_dict
from thaumatrope.errors import InputError

#: Decimals kept for numbers the editor writes (values, colours, angles, coordinates).
DECIMALS = 4
#: The most undo steps kept.
HISTORY = 200


def _rounded(values) -> list[float]:
    return [round(float(v), DECIMALS) for v in values]


class SceneEditor:
    """A scene document under edit. Each edit method returns ``None`` when applied, else the one
    line that says why the scene would be invalid (and leaves the document unchanged)."""

    def __init__(self, text: str, path: Path | None) -> None:
        self.path = path
        self._document = tomlkit.parse(text)
        self._scene = scene_from_dict(self._document.unwrap(), source=path)
        self._undo: list[tuple[str, str | None]] = []  # (document text, gesture)
        self._redo: list[str] = []
        self._saved = self.text()

    # -- reading -------------------------------------------------------------------------
    def scene(self) -> Scene:
        """The validated scene the document describes now."""
        return self._scene

    def text(self) -> str:
        """The document as it would be saved."""
        return tomlkit.dumps(self._document)

    @property
    def modified(self) -> bool:
        """Whether the document differs from the file it was read from (or last saved as)."""
        return self.text() != self._saved

    def points(self) -> list[list[float]]:
        """The transfer function's control points ``[value, r, g, b, alpha]`` (the default ramp when unset)."""
        return self._scene.transfer.points.tolist()

    # -- history -------------------------------------------------------------------------
    def undo(self) -> bool:
        """Go back one edit (a drag is one edit); False when there is none."""
        if not self._undo:
            return False
        self._redo.append(self.text())
        self._restore(self._undo.pop()[0])
        return True

    def redo(self) -> bool:
        """Re-apply the edit last undone; False when there is none."""
        if not self._redo:
            return False
        self._undo.append((self.text(), None))
        self._restore(self._redo.pop())
        return True

    def end_gesture(self) -> None:
        """A drag ended: the next edit of the same kind starts a new undo step."""
        if self._undo:
            self._undo[-1] = (self._undo[-1][0], None)

    def _restore(self, text: str) -> None:
        self._document = tomlkit.parse(text)
        self._scene = scene_from_dict(self._document.unwrap(), source=self.path)

    def _apply(self, change: Callable[[tomlkit.TOMLDocument], None], gesture: str | None = None) -> str | None:
        before = self.text()
        change(self._document)
        after = self.text()
        if after == before:
            return None
        try:
            scene = scene_from_dict(self._document.unwrap(), source=self.path)
        except InputError as error:
            self._document = tomlkit.parse(before)
            return str(error)
        if not (gesture is not None and self._undo and self._undo[-1][1] == gesture):
            self._undo.append((before, gesture))
            del self._undo[:-HISTORY]
        self._redo.clear()
        self._scene = scene
        return None

    # -- edits ---------------------------------------------------------------------------
    def set_points(self, points: list[list[float]], gesture: str | None = None) -> str | None:
        """Replace the control points (values sorted ascending)."""
        rows = sorted((_rounded(row) for row in points), key=lambda row: row[0])

        def change(document) -> None:
            array = tomlkit.array()
            array.multiline(True)
            for row in rows:
                array.append(row)
            _table(document, "transfer_function")["points"] = array

        return self._apply(change, gesture)

    def move_point(self, index: int, value: float, alpha: float, gesture: str | None = "point") -> str | None:
        """Drag point ``index`` to ``value`` (kept between its neighbours) and ``alpha`` (clamped to [0, 1])."""
        points = self.points()
        low = points[index - 1][0] if index > 0 else 0.0
        high = points[index + 1][0] if index + 1 < len(points) else 1.0
        points[index][0] = min(max(value, low), high)
        points[index][4] = min(max(alpha, 0.0), 1.0)
        return self.set_points(points, f"{gesture} {index}" if gesture else None)

    def set_point_colour(self, index: int, rgb, gesture: str | None = "colour") -> str | None:
        """Set point ``index``'s colour (each channel clamped to [0, 1])."""
        points = self.points()
        points[index][1:4] = [min(max(float(c), 0.0), 1.0) for c in rgb]
        return self.set_points(points, f"{gesture} {index}" if gesture else None)

    def add_point(self, value: float) -> str | None:
        """A new point at ``value`` with the colour and opacity the function has there."""
        rgba = self._scene.transfer.evaluate([value])[0]
        return self.set_points([*self.points(), [value, *rgba.tolist()]])

    def remove_point(self, index: int) -> str | None:
        """Remove point ``index`` (the last one cannot go)."""
        points = self.points()
        if len(points) <= 1:
            return "transfer_function.points: the last point cannot be removed"
        del points[index]
        return self.set_points(points)

    def set_window(self, low: float, high: float, gesture: str | None = "window") -> str | None:
        """The value window's low and high (in the window's own mode: percentiles or data values)."""
        if not low < high:
            return f"window: low ({low:g}) must be below high ({high:g})"

        def change(document) -> None:
            window = _table(document, "window")
            if "mode" not in window:
                window["mode"] = self._scene.window["mode"]
            window["low"], window["high"] = round(float(low), DECIMALS), round(float(high), DECIMALS)

        return self._apply(change, gesture)

    def set_preintegrated(self, on: bool) -> str | None:
        """Pre-integrated classification (Engel et al. 2001) on or off."""
        return self._apply(lambda document: _table(document, "transfer_function").__setitem__("preintegrated", on))

    def rotate(self, d_azimuth: float, d_elevation: float, gesture: str | None = "rotate") -> str | None:
        """Turn the view by the given degrees (azimuth wraps into [-180, 180], elevation is clamped to [-90, 90])."""
        azimuth = (self._scene.azimuth + d_azimuth + 180.0) % 360.0 - 180.0
        elevation = min(max(self._scene.elevation + d_elevation, -90.0), 90.0)

        def change(document) -> None:
            view = _table(document, "view")
            view["azimuth"], view["elevation"] = round(azimuth, 2), round(elevation, 2)

        return self._apply(change, gesture)

    def add_cut(self) -> str | None:
        """A cutting plane through the volume's centre, removing the half nearer the viewer (+z)."""

        def change(document) -> None:
            if "cuts" not in document:
                document["cuts"] = tomlkit.aot()
            cut = tomlkit.table()
            cut["point"], cut["normal"] = [0.5, 0.5, 0.5], [0.0, 0.0, 1.0]
            document["cuts"].append(cut)

        return self._apply(change)

    def set_cut(self, index: int, point, normal, gesture: str | None = "cut") -> str | None:
        """Move cut ``index``: its point (volume coordinates) and normal (the volume's physical frame)."""

        def change(document) -> None:
            cut = document["cuts"][index]
            cut["point"], cut["normal"] = _rounded(point), _rounded(normal)

        return self._apply(change, f"{gesture} {index}" if gesture else None)

    def remove_cut(self, index: int) -> str | None:
        """Remove cut ``index`` (the ``cuts`` key goes with the last one)."""

        def change(document) -> None:
            del document["cuts"][index]
            if not document["cuts"]:
                del document["cuts"]

        return self._apply(change)

    def set_probe(self, colour: str, centre) -> str | None:
        """Place the ``"red"`` or ``"green"`` probe at ``centre`` (volume coordinates). A scene
        without probes gets both at ``centre`` first: the other one is placed next."""

        def change(document) -> None:
            probes = _table(document, "probes")
            for name in ("red", "green"):
                if name not in probes:
                    probes[name] = _rounded(centre)
            probes[colour] = _rounded(centre)

        return self._apply(change)

    def set_traditional_gain(self, gain: float, gesture: str | None = "gain") -> str | None:
        """``[thaumatrope] traditional_gain``: the traditional condition dimmed to this share, so that the
        thaumatrope can match its brightness without losing its modulation (``renderer.brightness``)."""
        return self._apply(
            lambda document: _table(document, "thaumatrope").__setitem__("traditional_gain", round(float(gain), 3)),
            gesture,
        )

    # -- saving --------------------------------------------------------------------------
    def mark_saved(self) -> None:
        """The document was written: it is no longer modified."""
        self._saved = self.text()


def _table(document, name: str) -> Table:
    """``document[name]``, created (as a table at the end) when missing."""
    if name not in document:
        document[name] = tomlkit.table()
    return document[name]


