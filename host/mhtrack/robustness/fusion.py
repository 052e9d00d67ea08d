"""Modality weights by scene analysis (thesis §4.6, Eq. 4.7–4.11).

Colour usability follows the lighting class of the views; flow usability per target follows its
speed, its distance to the other targets and their heading difference (§4.6.2: flow is bad for a
target slower than V_st, or closer than d_min to another moving target heading within theta_min
of it). The rule table of the config maps the pair of classes to (W_col, W_flow); (0, 0) means
neither modality can be trusted and the target is declared lost.
"""

from __future__ import annotations

import numpy as np

LIGHTING_TO_COLOUR = {"good": "good", "ok": "ok", "insufficient": "bad", "saturated": "bad", "bad": "bad"}


def _heading_difference_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Absolute difference of the headings of velocities a and b (..., 2), degrees in [0, 180]."""
    ang = np.degrees(np.arctan2(a[..., 1], a[..., 0]) - np.arctan2(b[..., 1], b[..., 0]))
    return np.abs((ang + 180.0) % 360.0 - 180.0)


def flow_usabilities(positions: np.ndarray, velocities: np.ndarray, cfg) -> list[str]:
    """Usability class of the flow modality of every target, one pass over all pairs.

    Args:
        positions: (T, 3) target positions, m.
        velocities: (T, 3) target velocities, m/s.
        cfg: the ``[fusion]`` config.
    Returns:
        per target ``bad`` / ``good`` (binary classes) or ``bad`` / ``ok`` / ``good`` (ternary:
        ``ok`` within a factor two of a threshold on the good side).
    """
    xy, v = np.asarray(positions, dtype=np.float64)[:, :2], np.asarray(velocities, dtype=np.float64)[:, :2]
    speed = np.hypot(v[:, 0], v[:, 1])
    gap = xy[None, :, :] - xy[:, None, :]
    # a standing neighbour has no flow to be confused with
    neighbour = ((np.hypot(gap[..., 0], gap[..., 1]) < cfg.distance_threshold)
                 & (speed[None, :] >= cfg.speed_threshold) & ~np.eye(len(xy), dtype=bool))
    heading = _heading_difference_deg(v[:, None, :], v[None, :, :])
    bad = (speed < cfg.speed_threshold) | np.any(neighbour & (heading < cfg.heading_threshold_deg), axis=1)
    ternary = cfg.classes == "ternary"
    ok = ternary & ((speed < 2 * cfg.speed_threshold)
                    | np.any(neighbour & (heading < 2 * cfg.heading_threshold_deg), axis=1))
    return ["bad" if b else "ok" if o else "good" for b, o in zip(bad, ok)]


def flow_usability(index: int, positions: np.ndarray, velocities: np.ndarray, cfg) -> str:
    """Usability class of the flow modality for target ``index`` (see :func:`flow_usabilities`)."""
    return flow_usabilities(positions, velocities, cfg)[index]


def colour_usability(lighting_classes, cfg) -> str:
    """Usability class of the colour modality from the views' lighting classes (§4.6.1): the
    majority class of the views; with binary classes ``ok`` counts as good."""
    if not lighting_classes:
        return "good"
    mapped = [LIGHTING_TO_COLOUR.get(c, "good") for c in lighting_classes]
    if cfg.classes == "binary":
        mapped = ["good" if m == "ok" else m for m in mapped]
    values, counts = np.unique(mapped, return_counts=True)
    order = {"bad": 0, "ok": 1, "good": 2}
    best = max(zip(counts, [-order[v] for v in values], values))  # ties go to the worse class
    return str(best[2])


def modality_weights(colour: str, flow: str, cfg, flow_enabled: bool = True) -> tuple[float, float]:
    """(W_col, W_flow) for a pair of usability classes by the rule table (Eq. 4.10). With fusion
    off, the fixed weights of the config. Without flow, colour alone, whatever the light: even dim
    colour still carries some information (§4.6.3)."""
    if not flow_enabled:
        return 1.0, 0.0
    if not cfg.enabled:
        w = (cfg.fixed_w_colour, cfg.fixed_w_flow)
    else:
        rules = {(r.colour, r.flow): (r.w_colour, r.w_flow) for r in cfg.rules}
        w = rules[(colour, flow)]
    return w
