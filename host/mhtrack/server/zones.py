"""Named floor zones for safety systems (thesis §6.6.2: work table, handover zone, robot cell).

A zone is a polygon on the floor (x, y in metres). Every zone raises ``zone_enter`` / ``zone_leave``
when a target's floor position (its box's footprint centre) crosses its border. A zone with a
``safety_distance`` > 0 is a robot zone (the thesis's safe working distance, §6.6.2.6): a target
whose distance to the polygon (0 inside) falls to the safety distance or below raises ``intrusion``,
and ``intrusion_cleared`` once it is farther again. A target that disappears from the target list
while inside a zone or intruding raises ``zone_leave`` / ``intrusion_cleared`` with
``"reason": "target_gone"``, so that a safety system can tell it from a target that walked out.
Borders are exact (no hysteresis): every breach raises an event.
"""

from __future__ import annotations

import dataclasses
import math
import threading
from dataclasses import dataclass

import numpy as np


class ZoneError(ValueError):
    """An invalid zone definition; the message names the zone and the problem."""


@dataclass(frozen=True)
class Zone:
    """A named floor polygon.

    Attributes:
        name: zone name.
        polygon: (x, y) vertices in order, metres, at least 3.
        safety_distance: metres; > 0 makes it a robot zone with intrusion events, 0 a plain zone.
    """

    name: str
    polygon: tuple[tuple[float, float], ...]
    safety_distance: float = 0.0

    @classmethod
    def from_json(cls, data) -> "Zone":
        """Zone from ``{"name": str, "polygon": [[x, y], ...], "safety_distance": m}``."""
        if not isinstance(data, dict):
            raise ZoneError(f"a zone must be an object with name, polygon, safety_distance; got {data!r}")
        unknown = set(data) - {"name", "polygon", "safety_distance"}
        if unknown:
            raise ZoneError(f"zone: unknown key(s) {', '.join(sorted(unknown))}; "
                            "allowed: name, polygon, safety_distance")
        name = data.get("name")
        if not isinstance(name, str) or not name.strip():
            raise ZoneError(f"zone: name must be a non-empty string, got {name!r}")
        poly = data.get("polygon")
        if (not isinstance(poly, list) or len(poly) < 3
                or not all(isinstance(p, list) and len(p) == 2 and all(_is_number(v) for v in p) for p in poly)):
            raise ZoneError(f"zone {name!r}: polygon must be a list of at least 3 [x, y] points (m), got {poly!r}")
        dist = data.get("safety_distance", 0.0)
        if not _is_number(dist) or dist < 0:
            raise ZoneError(f"zone {name!r}: safety_distance must be a number >= 0 (m), got {dist!r}")
        return cls(name, tuple((float(x), float(y)) for x, y in poly), float(dist))

    @classmethod
    def from_config(cls, zc) -> "Zone":
        """Zone from a ``[[server.zone]]`` entry (polygon given flat: x0, y0, x1, y1, ...)."""
        flat = list(zc.polygon)
        if len(flat) % 2:
            raise ZoneError(f"server.zone {zc.name!r}: polygon needs x, y pairs, got {len(flat)} numbers")
        return cls.from_json({"name": zc.name, "polygon": [flat[i:i + 2] for i in range(0, len(flat), 2)],
                              "safety_distance": zc.safety_distance})

    def to_json(self) -> dict:
        return {"name": self.name, "polygon": [list(p) for p in self.polygon],
                "safety_distance": self.safety_distance}

    def contains(self, x: float, y: float) -> bool:
        """True when (x, y) lies inside the polygon or on its border (even-odd rule)."""
        if self.distance(x, y, inside_is_zero=False) == 0.0:
            return True
        inside = False
        pts = self.polygon
        for (x0, y0), (x1, y1) in zip(pts, pts[1:] + pts[:1]):
            if (y0 > y) != (y1 > y):
                if x < x0 + (y - y0) * (x1 - x0) / (y1 - y0):
                    inside = not inside
        return inside

    def distance(self, x: float, y: float, inside_is_zero: bool = True) -> float:
        """Distance (m) from (x, y) to the polygon: 0 inside, else to the nearest edge."""
        p = np.asarray(self.polygon, dtype=np.float64)
        a, b = p, np.roll(p, -1, axis=0)
        ab = b - a
        t = np.clip(np.einsum("ij,ij->i", np.array([x, y]) - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab),
                                                                                   1e-300), 0.0, 1.0)
        d = float(np.min(np.hypot(a[:, 0] + t * ab[:, 0] - x, a[:, 1] + t * ab[:, 1] - y)))
        if inside_is_zero and d > 0.0 and self.contains(x, y):
            return 0.0
        return d

    def relevant(self, x: float, y: float) -> bool:
        """A target matters to the zone: inside it, or for a robot zone within the safety distance."""
        return self.distance(x, y) <= self.safety_distance if self.safety_distance > 0 else self.contains(x, y)


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


class ZoneMonitor:
    """Keeps the zones and each target's inside / intruding state; thread-safe."""

    def __init__(self, zones=()):
        self._lock = threading.Lock()
        self._zones: dict[str, Zone] = {}
        self._inside: set[tuple[str, int]] = set()
        self._intruding: set[tuple[str, int]] = set()
        for z in zones:
            self.set_zone(z)

    def zones(self) -> list[Zone]:
        with self._lock:
            return list(self._zones.values())

    def get(self, name: str) -> Zone | None:
        with self._lock:
            return self._zones.get(name)

    def set_zone(self, zone: Zone) -> None:
        """Add or replace a zone; targets are re-evaluated against it on the next frame."""
        with self._lock:
            self._zones[zone.name] = zone
            self._forget(zone.name)

    def remove_zone(self, name: str) -> bool:
        with self._lock:
            self._forget(name)
            return self._zones.pop(name, None) is not None

    def _forget(self, name: str) -> None:
        self._inside = {k for k in self._inside if k[0] != name}
        self._intruding = {k for k in self._intruding if k[0] != name}

    def update(self, frame: int, targets) -> list[dict]:
        """Events of this frame for ``targets`` (objects with ``id`` and ``position``)."""
        events = []
        with self._lock:
            present = {t.id: t for t in targets}
            for zone in self._zones.values():
                for tid, t in present.items():
                    x, y = float(t.position[0]), float(t.position[1])
                    key = (zone.name, tid)
                    inside = zone.contains(x, y)
                    if inside and key not in self._inside:
                        self._inside.add(key)
                        events.append({"type": "zone_enter", "frame": frame, "zone": zone.name, "id": tid})
                    elif not inside and key in self._inside:
                        self._inside.discard(key)
                        events.append({"type": "zone_leave", "frame": frame, "zone": zone.name, "id": tid})
                    if zone.safety_distance > 0:
                        d = zone.distance(x, y)
                        if d <= zone.safety_distance and key not in self._intruding:
                            self._intruding.add(key)
                            events.append({"type": "intrusion", "frame": frame, "zone": zone.name, "id": tid,
                                           "distance": round(d, 4), "safety_distance": zone.safety_distance,
                                           "position": [x, y]})
                        elif d > zone.safety_distance and key in self._intruding:
                            self._intruding.discard(key)
                            events.append({"type": "intrusion_cleared", "frame": frame, "zone": zone.name,
                                           "id": tid, "distance": round(d, 4)})
            for kind, keys in (("zone_leave", self._inside), ("intrusion_cleared", self._intruding)):
                gone = sorted(k for k in keys if k[1] not in present)
                for name, tid in gone:
                    keys.discard((name, tid))
                    events.append({"type": kind, "frame": frame, "zone": name, "id": tid, "reason": "target_gone"})
        return events

    def process(self, snapshot):
        """The snapshot with this frame's zone events appended to its events."""
        events = self.update(snapshot.frame, snapshot.targets)
        if not events:
            return snapshot
        return dataclasses.replace(snapshot, events=tuple(snapshot.events) + tuple(events))

    def intruding(self) -> list[tuple[str, int]]:
        """(zone, target id) pairs currently closer than the zone's safety distance."""
        with self._lock:
            return sorted(self._intruding)
