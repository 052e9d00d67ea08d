"""Scene geometry: unit meshes, the static room, the articulated walking figures, light panels.

Everything is a list of :class:`Part`: a unit mesh (box, cylinder, sphere, or a square grid for
the room's surfaces), the 4x4 matrix that places it in the world (metres, z up), an albedo colour
and a material. The renderer draws parts instanced; the tests use the same parts to bound a figure
exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mhtrack.simulator.scenario import Scenario, TargetSpec

# materials, as the fragment shaders know them
PLAIN, FLOOR, WALL, EMISSIVE, CEILING = 0, 1, 2, 3, 4
# "grid" (walls, ceiling) and "plane" (floor) meshes are the room's surfaces, drawn by their own
# shader; ROOM_MESHES lists them
MESHES = ("box", "cylinder", "sphere", "grid", "plane")
ROOM_MESHES = ("grid", "plane")
GRID_CELLS = 6
SHOE_RGB = (45, 40, 38)


@dataclass(frozen=True)
class Part:
    mesh: str            # one of MESHES
    matrix: np.ndarray   # (4, 4) float64 local -> world
    colour: tuple        # albedo RGB in [0, 1] (EMISSIVE: radiance)
    material: int = PLAIN
    label: int = 0       # 1 + index of the target in the scenario, 0 = scenery


# unit meshes --------------------------------------------------------------------------------

def box_mesh() -> tuple[np.ndarray, np.ndarray]:
    """Unit cube [-0.5, 0.5]^3: (24, 6) float32 position+normal, (36,) uint32 indices."""
    verts, idx = [], []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            n = np.zeros(3)
            n[axis] = sign
            u, v = np.eye(3)[(axis + 1) % 3], np.eye(3)[(axis + 2) % 3]
            base = len(verts)
            for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                verts.append(np.concatenate([0.5 * (n + a * u + b * v), n]))
            # counter-clockwise seen from outside (u x v = +n), so that back faces can be culled
            quad = [base, base + 1, base + 2, base, base + 2, base + 3]
            idx += quad if sign > 0 else quad[::-1]
    return np.array(verts, np.float32), np.array(idx, np.uint32)


def cylinder_mesh(segments: int = 14) -> tuple[np.ndarray, np.ndarray]:
    """Radius 1 around z, z in [0, 1], with caps: (V, 6) float32 position+normal, indices
    (triangles counter-clockwise seen from outside, as for every mesh here)."""
    verts, idx = [], []
    ang = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    for a in ang:
        c, s = math.cos(a), math.sin(a)
        verts += [[c, s, 0, c, s, 0], [c, s, 1, c, s, 0]]
    for i in range(segments):
        j = (i + 1) % segments
        idx += [2 * i, 2 * j, 2 * j + 1, 2 * i, 2 * j + 1, 2 * i + 1]
    for z, nz in ((0.0, -1.0), (1.0, 1.0)):
        centre = len(verts)
        verts.append([0, 0, z, 0, 0, nz])
        for a in ang:
            verts.append([math.cos(a), math.sin(a), z, 0, 0, nz])
        for i in range(segments):
            tri = [centre, centre + 1 + i, centre + 1 + (i + 1) % segments]
            idx += tri if nz > 0 else tri[::-1]
    return np.array(verts, np.float32), np.array(idx, np.uint32)


def sphere_mesh(rings: int = 8, segments: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """Unit sphere: (V, 6) float32 position+normal, indices."""
    verts, idx = [], []
    for r in range(rings + 1):
        th = np.pi * r / rings
        for s in range(segments + 1):
            ph = 2 * np.pi * s / segments
            p = [math.sin(th) * math.cos(ph), math.sin(th) * math.sin(ph), math.cos(th)]
            verts.append(p + p)
    for r in range(rings):
        for s in range(segments):
            a = r * (segments + 1) + s
            b = a + segments + 1
            idx += [a, b, a + 1, a + 1, b, b + 1]
    return np.array(verts, np.float32), np.array(idx, np.uint32)


def grid_mesh(cells: int = GRID_CELLS) -> tuple[np.ndarray, np.ndarray]:
    """Unit square [-0.5, 0.5]^2 at z = 0 facing +z, in cells x cells quads (so that lighting
    computed per vertex follows the light's fall-off across a wall)."""
    t = np.linspace(-0.5, 0.5, cells + 1)
    x, y = np.meshgrid(t, t)
    verts = np.zeros((x.size, 6), np.float32)
    verts[:, 0], verts[:, 1], verts[:, 5] = x.ravel(), y.ravel(), 1.0
    idx = []
    for j in range(cells):
        for i in range(cells):
            a = j * (cells + 1) + i
            idx += [a, a + 1, a + cells + 2, a, a + cells + 2, a + cells + 1]
    return verts, np.array(idx, np.uint32)


MESH_BUILDERS = {"box": box_mesh, "cylinder": cylinder_mesh, "sphere": sphere_mesh, "grid": grid_mesh,
                 "plane": lambda: grid_mesh(1)}


def mesh_vertices(mesh: str) -> np.ndarray:
    """(V, 3) float64 vertex positions of a unit mesh."""
    return MESH_BUILDERS[mesh]()[0][:, :3].astype(np.float64)


def part_vertices(parts: list[Part]) -> np.ndarray:
    """(N, 3) world positions of every vertex of the parts (they bound the rendered surface)."""
    out = []
    for p in parts:
        v = mesh_vertices(p.mesh)
        out.append(v @ p.matrix[:3, :3].T + p.matrix[:3, 3])
    return np.concatenate(out) if out else np.zeros((0, 3))


def _affine(columns, origin) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = np.stack(columns, axis=1)
    m[:3, 3] = origin
    if np.linalg.det(m[:3, :3]) <= 0:  # a mirror would turn front faces into culled back faces
        raise ValueError("part matrices must preserve orientation")
    return m


def box(lo, hi, colour, material=PLAIN, label=0) -> Part:
    """Axis-aligned box from corner ``lo`` to corner ``hi`` (metres)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return Part("box", _affine(np.diag(hi - lo), (lo + hi) / 2), tuple(colour), material, label)


def _plane(centre, u, v, colour, material, mesh="grid") -> Part:
    """A room surface spanning ``u`` x ``v`` around ``centre``, facing u x v (into the room)."""
    u, v = np.asarray(u, float), np.asarray(v, float)
    n = np.cross(u, v)
    return Part(mesh, _affine([u, v, n / np.linalg.norm(n)], centre), tuple(colour), material)


def _rgb(c) -> tuple:
    return tuple(float(v) / 255.0 for v in c)


# the static room ----------------------------------------------------------------------------

def room_parts(sc: Scenario) -> list[Part]:
    """Floor (tiled texture), walls, ceiling, and unless disabled a table with a robot arm and a
    robot-cell block along the far wall."""
    sx, sy, sz = sc.room.size
    wall = (0.74, 0.71, 0.64)
    parts = [_plane((sx / 2, sy / 2, 0), (sx, 0, 0), (0, sy, 0), (0.55, 0.55, 0.53), FLOOR, "plane"),
             _plane((0, sy / 2, sz / 2), (0, sy, 0), (0, 0, sz), wall, WALL),
             _plane((sx, sy / 2, sz / 2), (0, 0, sz), (0, sy, 0), wall, WALL),
             _plane((sx / 2, 0, sz / 2), (0, 0, sz), (sx, 0, 0), wall, WALL),
             _plane((sx / 2, sy, sz / 2), (sx, 0, 0), (0, 0, sz), wall, WALL),
             _plane((sx / 2, sy / 2, sz), (0, sy, 0), (sx, 0, 0), (0.85, 0.85, 0.85), CEILING)]
    if sc.room.furniture:
        # Table with a robot arm against the far wall (y = sy), robot-cell block in the far corner.
        tx, ty, tw, td = 0.3 * sx, sy - 0.35, min(1.4, 0.3 * sx), 0.6
        top = (0.62, 0.45, 0.30)
        parts.append(box((tx - tw / 2, ty - td / 2, 0.72), (tx + tw / 2, ty + td / 2, 0.76), top))
        for dx in (-1, 1):
            for dy in (-1, 1):
                lx, ly = tx + dx * (tw / 2 - 0.05), ty + dy * (td / 2 - 0.05)
                parts.append(box((lx - 0.025, ly - 0.025, 0), (lx + 0.025, ly + 0.025, 0.72), (0.3, 0.3, 0.3)))
        orange = (0.92, 0.45, 0.08)
        base = np.array([tx, ty, 0.76])
        parts.append(Part("cylinder", _affine(np.diag([0.09, 0.09, 0.12]), base), orange))
        parts.append(Part("cylinder", _affine([(0.06, 0, 0), (0, 0.06, 0), (0.25, -0.1, 0.35)],
                                              base + (0, 0, 0.12)), orange))
        parts.append(Part("sphere", _affine(np.diag([0.07] * 3), base + (0.25, -0.1, 0.47)), (0.3, 0.3, 0.32)))
        cw = min(0.7, 0.12 * sx)
        parts.append(box((sx - cw - 0.05, sy - cw - 0.05, 0), (sx - 0.05, sy - 0.05, 1.1), (0.35, 0.38, 0.42)))
        parts.append(box((sx - cw - 0.05, sy - cw - 0.05, 1.1), (sx - 0.05, sy - 0.05, 1.14), (0.9, 0.8, 0.1)))
    return parts


def light_parts(sc: Scenario, frame: float, light_scale: float = 1.0) -> list[Part]:
    """A glowing ceiling panel at each light, as bright as its (scaled) scheduled intensity."""
    sz = sc.room.size[2]
    parts = []
    for light in sc.lights:
        x, y, z = light.position
        top = min(z + 0.02, sz)
        v = min(1.0, 1.5 * light.intensity(frame) * light_scale)
        parts.append(box((x - 0.3, y - 0.3, top - 0.03), (x + 0.3, y + 0.3, top), (v, v, v), EMISSIVE))
    return parts


# walking figures ----------------------------------------------------------------------------

def _heading_and_distance(t: TargetSpec, frame: float) -> tuple[float, float, float]:
    """Heading (rad, from +x), distance walked so far (m) and speed (m/frame) at ``frame``."""
    keys = np.asarray(t.path, dtype=np.float64)
    seg = np.diff(keys[:, 1:], axis=0)
    lengths = np.linalg.norm(seg, axis=1)
    if len(seg) == 0:
        return 0.0, 0.0, 0.0
    k = int(np.clip(np.searchsorted(keys[:, 0], frame, side="right") - 1, 0, len(seg) - 1))
    moving = np.nonzero(lengths > 1e-9)[0]
    if len(moving) == 0:
        return 0.0, 0.0, 0.0
    # Standing still keeps the heading of the last walk (or of the first, before any).
    prior = moving[moving <= k]
    j = prior[-1] if len(prior) else moving[0]
    heading = math.atan2(seg[j, 1], seg[j, 0])
    dt = keys[k + 1, 0] - keys[k, 0]
    frac = np.clip((frame - keys[k, 0]) / dt, 0.0, 1.0)
    walked = float(lengths[:k].sum() + frac * lengths[k])
    return heading, walked, float(lengths[k] / dt)


def figure_parts(t: TargetSpec, frame: float, fps: float, label: int = 0) -> list[Part]:
    """The parts of target ``t`` at ``frame`` (empty while it is absent): legs, pelvis, torso, arms,
    neck, head and hair, scaled with its height, facing its direction of travel, legs and arms
    swinging with the distance walked. Its footprint centre is the path position."""
    pos = t.position(frame)
    if pos is None:
        return []
    h = t.height
    s = h / 1.75
    heading, walked, speed = _heading_and_distance(t, frame)
    f = np.array([math.cos(heading), math.sin(heading), 0.0])
    lat = np.array([-f[1], f[0], 0.0])
    up = np.array([0.0, 0.0, 1.0])
    stride = 1.5 * s  # one gait cycle = two steps
    amplitude = 0.33 * min(1.0, speed * fps / 1.3)
    swing = amplitude * math.sin(2 * math.pi * walked / stride)
    leg = 0.50 * h
    bob = leg * (1 - math.cos(swing))  # the stance foot stays on the floor
    ground = np.array([pos[0], pos[1], 0.0])
    shirt, trousers, skin, hair = _rgb(t.shirt), _rgb(t.trousers), _rgb(t.skin), _rgb(t.hair)

    def at(forward, left, z):
        return ground + forward * f + left * lat + (z - bob) * up

    def limb(pivot, angle, length, radius, colour):
        # Cylinder hanging from ``pivot``, swung forward by ``angle`` about the lateral axis.
        d = -math.cos(angle) * up + math.sin(angle) * f
        across = math.cos(angle) * f + math.sin(angle) * up
        return Part("cylinder", _affine([radius * across, -radius * lat, length * d], pivot), colour, PLAIN, label)

    def ellipsoid(centre, rf, rl, rz, colour):
        return Part("sphere", _affine([rf * f, rl * lat, rz * up], centre), colour, PLAIN, label)

    def column(z0, z1, rf, rl, colour):
        return Part("cylinder", _affine([rf * f, rl * lat, (z1 - z0) * up], at(0, 0, z0)), colour, PLAIN, label)

    parts = []
    for side, sign in ((1.0, 1.0), (-1.0, -1.0)):
        angle = sign * swing
        hip = at(0, side * 0.085 * s, leg)
        parts.append(limb(hip, angle, leg - 0.06 * s, 0.085 * s, trousers))
        d = -math.cos(angle) * up + math.sin(angle) * f
        ankle = hip + (leg - 0.06 * s) * d
        centre = ankle + 0.035 * s * f - 0.03 * s * up
        parts.append(Part("box", _affine([0.25 * s * f, 0.10 * s * lat, 0.06 * s * up], centre),
                          _rgb(SHOE_RGB), PLAIN, label))
        shoulder = at(0, side * 0.22 * s, 0.80 * h)
        arm = -0.8 * angle
        parts.append(limb(shoulder, arm, 0.17 * h, 0.048 * s, shirt))
        dd = -math.cos(arm) * up + math.sin(arm) * f
        parts.append(limb(shoulder + 0.17 * h * dd, arm, 0.15 * h, 0.038 * s, skin))
    parts.append(column(0.46 * h, 0.56 * h, 0.14 * s, 0.175 * s, trousers))
    parts.append(column(0.55 * h, 0.815 * h, 0.15 * s, 0.19 * s, shirt))
    parts.append(ellipsoid(at(0, 0, 0.815 * h), 0.14 * s, 0.2 * s, 0.045 * s, shirt))
    parts.append(column(0.80 * h, 0.875 * h, 0.065 * s, 0.065 * s, skin))
    parts.append(ellipsoid(at(0, 0, h - 0.12 * s), 0.105 * s, 0.095 * s, 0.12 * s, skin))
    parts.append(ellipsoid(at(-0.012 * s, 0, h - 0.095 * s), 0.108 * s, 0.1 * s, 0.095 * s, hair))
    return parts


def figure_box(t: TargetSpec, frame: float, fps: float) -> np.ndarray | None:
    """(8, 3) corners of the tightest box around the figure, aligned with its heading (world, m)."""
    parts = figure_parts(t, frame, fps)
    if not parts:
        return None
    heading, _, _ = _heading_and_distance(t, frame)
    f = np.array([math.cos(heading), math.sin(heading), 0.0])
    lat = np.array([-f[1], f[0], 0.0])
    axes = np.stack([f, lat, [0.0, 0.0, 1.0]])
    local = part_vertices(parts) @ axes.T
    lo, hi = local.min(axis=0), local.max(axis=0)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    return corners @ axes


def dynamic_parts(sc: Scenario, frame: float, light_scale: float = 1.0) -> list[Part]:
    """Everything that changes with the frame: the figures and the light panels."""
    parts = light_parts(sc, frame, light_scale)
    for i, t in enumerate(sc.targets):
        parts += figure_parts(t, frame, sc.scenario.fps, label=i + 1)
    return parts
