"""Whether the positions the tracker publishes can be trusted now (docs/protocol.md, "Freshness
and health").

A robot stops or slows on these positions, so it must be able to tell a healthy tracker in an
empty room from one that is blind, stalled or behind. Every snapshot carries a :class:`Health`:
the engine fills in what it knows of its cameras, background model and detection
(:func:`engine_health`), and the live service adds its state, the processing lag and the
deadline. ``ok`` is false on any condition that makes the positions unreliable, and each such
condition is named in ``problems``; a client treats the workspace as occupied while ``ok`` is
false.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping, Sequence

CAMERA_UP, CAMERA_LAGGING, CAMERA_STOPPED = "up", "lagging", "stopped"
CAMERA_STATES = (CAMERA_UP, CAMERA_LAGGING, CAMERA_STOPPED)


@dataclass(frozen=True)
class Health:
    """The health of one frame set, or of the service between frame sets (a heartbeat).

    Attributes:
        cameras: camera name -> "up" (it delivered the frame set), "lagging" (it failed its last
            frames, fewer than the source counts as stopped: its view is left out of them) or
            "stopped"; only the cameras the engine reports on.
        background_updating: cameras whose background model is being rebuilt (after a light
            change). Not a problem by itself: once a view detects again (``detection_paused``)
            only the pixels the tracked people hide are still being rebuilt.
        detection_paused: cameras left out of detection this frame set (failed, flooded with
            foreground, or rebuilding their background model); every camera while detection is
            switched off. A person seen only there would not be found.
        lag_ms: processing lag, milliseconds from the capture of the last frame set to its
            publication.
        lag_limit_ms: the lag above which the positions count as unreliable, milliseconds.
        deadline_missed: no frame set has been processed within [server] deadline_ms.
        expired: the last positions are older than [server] lifespan_ms (their valid_until has
            passed).
        state: the service's state (running / standby / stopped); positions are current only
            while running.
        notes: further reasons why the positions are unreliable, from the engine or the server.
    """

    cameras: Mapping[str, str] = field(default_factory=dict)
    background_updating: tuple[str, ...] = ()
    detection_paused: tuple[str, ...] = ()
    lag_ms: float = 0.0
    lag_limit_ms: float = float("inf")
    deadline_missed: bool = False
    expired: bool = False
    state: str = "running"
    notes: tuple[str, ...] = ()

    @property
    def problems(self) -> tuple[str, ...]:
        """One line per condition that makes the positions unreliable (none: ``ok``)."""
        out = [f"camera {name} {state}" for name, state in self.cameras.items() if state != CAMERA_UP]
        if self.detection_paused:
            out.append(f"detection paused in {', '.join(self.detection_paused)}")
        if self.lag_ms > self.lag_limit_ms:
            out.append(f"processing lag {self.lag_ms:.0f} ms, over {self.lag_limit_ms:.0f} ms")
        if self.deadline_missed:
            out.append("deadline missed: no frame set processed in time")
        if self.expired:
            out.append("positions expired: older than their lifespan")
        if self.state != "running":
            out.append(f"tracker {self.state}: positions not updated")
        return tuple(out) + self.notes

    @property
    def ok(self) -> bool:
        return not self.problems

    def to_dict(self) -> dict:
        """JSON-ready dict (the ``health`` object of docs/protocol.md)."""
        return {"ok": self.ok, "problems": list(self.problems), "cameras": dict(self.cameras),
                "background_updating": list(self.background_updating),
                "detection_paused": list(self.detection_paused), "lag_ms": round(self.lag_ms, 3),
                "deadline_missed": self.deadline_missed, "expired": self.expired, "state": self.state}


def camera_state(failures: int, stopped_after: int) -> str:
    """A camera's state from the frames it failed in a row (``failures``) and the count from which
    its source reports it stopped."""
    if failures <= 0:
        return CAMERA_UP
    return CAMERA_LAGGING if failures < stopped_after else CAMERA_STOPPED


def engine_health(cameras: Sequence[str], states: Sequence[str], updating: Sequence[int],
                  detection_views: Sequence[bool] | None, detecting: bool) -> Health:
    """What a tracker engine knows of one frame set: ``states`` per camera (:data:`CAMERA_STATES`),
    the indices of the cameras whose background model is ``updating``, the views detection may use
    (None: all) and whether detection is on at all."""
    if not detecting:
        paused = tuple(cameras)
    elif detection_views is None:
        paused = ()
    else:
        paused = tuple(name for name, used in zip(cameras, detection_views) if not used)
    return Health(cameras=dict(zip(cameras, states)), background_updating=tuple(cameras[m] for m in updating),
                  detection_paused=paused)


__all__ = ["Health", "CAMERA_STATES", "CAMERA_UP", "CAMERA_LAGGING", "CAMERA_STOPPED", "camera_state",
           "engine_health"]
