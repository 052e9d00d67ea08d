"""Rendering of a scenario with moderngl (headless EGL; Mesa's llvmpipe where there is no GPU).

Every part is drawn with Lambertian shading (ambient plus point lights with a soft inverse-square
fall-off, soft shadows of the figures on the floor) and a depth buffer; the projection is the
OpenCV camera exactly (x right, y down, z forward, pixel (i, j) centred on the continuous pixel
coordinate (i, j)). The same fragment shader applies the camera: gain, Poisson shot noise,
clipping at the white point, 8 bits BGR; it also writes an 8-bit target-label image and the
noise-free V. With optical blur a second pass is needed: pass 1 writes float radiance, pass 2
blurs it and applies the camera.

Image values are linear: a surface of albedo a under irradiance E gives a * E * gain, and 1.0 is
the white point (255). Shot noise: a pixel of pre-gain value v (0-255 scale) collects
Poisson(v / k) electrons with k = NOISE_DN_PER_ELECTRON * noise_gain, and reads k * gain * that
(sampled from a table of Poisson quantiles below 12 electrons, the normal approximation above).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mhtrack.camera import Camera
from mhtrack.simulator.scenario import Scenario
from mhtrack.simulator.scene import (MESH_BUILDERS, MESHES, ROOM_MESHES, Part, dynamic_parts, figure_parts,
                                     room_parts)

MAX_LIGHTS = 32
LIGHT_POWER = 2.0          # irradiance of a light of intensity 1 seen head-on at distance 0
LIGHT_FALLOFF_M = 2.5      # distance at which a light's irradiance has halved
NOISE_DN_PER_ELECTRON = 0.05  # at noise_gain 1: noise std 2.5 DN at mid-grey (128)
NEAR_M, FAR_M = 0.05, 500.0
# Lighting classes from the true intensity (mean of the noise-free V = max(R, G, B) before
# clipping, 1 = white point): below 0.15 (a mean under ~38 of 255) the scene is too dark to
# see clothing colours; above 0.70 (~180) most bright surfaces clip.
INSUFFICIENT_BELOW = 0.15
SATURATED_ABOVE = 0.70
LIGHTING_LABELS = ("insufficient", "good", "saturated")


class SimulatorError(RuntimeError):
    """The simulator cannot run (no OpenGL context, unwritable output, ...)."""


def lighting_label(intensity: float) -> str:
    """The lighting class a person would give an image of this true intensity."""
    if intensity < INSUFFICIENT_BELOW:
        return "insufficient"
    if intensity > SATURATED_ABOVE:
        return "saturated"
    return "good"


def projection_matrix(cam: Camera, near: float = NEAR_M, far: float = FAR_M) -> np.ndarray:
    """(4, 4) world -> clip matrix of ``cam`` (distortion-free cameras only).

    GL window x = u + 0.5 and window y = v + 0.5 for OpenCV pixel coordinates (u, v), so window
    row v (counted from the bottom, as glReadPixels returns rows) is image row v and pixel index i
    covers u in [i - 0.5, i + 0.5): OpenCV's convention.
    """
    if np.any(cam.dist):
        raise SimulatorError(f"camera {cam.name!r}: the renderer draws distortion-free cameras only")
    w, h = cam.width, cam.height
    fx, fy, cx, cy = cam.K[0, 0], cam.K[1, 1], cam.K[0, 2], cam.K[1, 2]
    proj = np.array([[2 * fx / w, 0, 2 * (cx + 0.5) / w - 1, 0],
                     [0, 2 * fy / h, 2 * (cy + 0.5) / h - 1, 0],
                     [0, 0, (far + near) / (far - near), -2 * far * near / (far - near)],
                     [0, 0, 1, 0]])
    view = np.eye(4)
    view[:3, :3], view[:3, 3] = cam.R, cam.t
    return proj @ view


def depth_to_z(depth: np.ndarray, near: float = NEAR_M, far: float = FAR_M) -> np.ndarray:
    """Window depth in [0, 1] -> camera-frame z (metres)."""
    ndc = 2.0 * depth.astype(np.float64) - 1.0
    return 2.0 * far * near / (far + near - ndc * (far - near))


_SCENE_VS = """
// ROOM: the room's surfaces (floor, walls, ceiling); their irradiance is computed per vertex
// here (the walls and ceiling are fine grids), or for the floor read from the light map.
uniform mat4 mvp;
in vec3 in_pos;
in vec3 in_normal;
in vec4 m0; in vec4 m1; in vec4 m2; in vec4 m3;
in vec3 in_colour;
in float in_material;
in float in_label;
out vec3 v_world;
out vec3 v_normal;
flat out vec3 v_colour;
flat out int v_material;
flat out float v_label;
#if ROOM
uniform vec3 light_pos[N_LIGHTS + 1];
uniform float light_strength[N_LIGHTS + 1];
uniform float ambient;
uniform float inv_falloff2;
out float v_irradiance;
#endif
void main() {
    mat4 model = mat4(m0, m1, m2, m3);
    vec4 w = model * vec4(in_pos, 1.0);
    v_world = w.xyz;
    v_normal = transpose(inverse(mat3(model))) * in_normal;
    v_colour = in_colour;
    v_material = int(in_material + 0.5);
    v_label = in_label;
#if ROOM
    vec3 n = normalize(v_normal);
    float e = ambient;
    for (int i = 0; i < N_LIGHTS; ++i) {
        vec3 d = light_pos[i] - w.xyz;
        float dist2 = max(dot(d, d), 1e-12);
        e += light_strength[i] * max(dot(n, d) * inversesqrt(dist2), 0.0) / (1.0 + dist2 * inv_falloff2);
    }
    v_irradiance = e;
#endif
    gl_Position = mvp * w;
}
"""

_HASH = """
uint mh_hash(uint x) {
    x ^= x >> 16u; x *= 0x7feb352du; x ^= x >> 15u; x *= 0x846ca68bu; x ^= x >> 16u;
    return x;
}
uint mh_hash3(uint a, uint b, uint c) { return mh_hash(a ^ mh_hash(b ^ mh_hash(c))); }
float mh_unit(uint h) { return (float(h >> 8u) + 0.5) * (1.0 / 16777216.0); }
"""

_CAMERA = """
// The camera: gain, Poisson shot noise, clipping at the white point, 8-bit BGR.
uniform float gain;
uniform float dn_per_electron;
uniform uint noise_seed;
uniform sampler2D poisson_table;  // quantiles, see poisson_table()
// One 32-bit hash per channel: its top bits pick a quantile column, the rest round the table row.
// Below POISSON_ROWS / POISSON_STEPS electrons the table row holds Poisson quantiles (the row is
// rounded up or down at random so that the mean stays lambda); above, the last row holds standard
// normal quantiles for lambda + sqrt(lambda) z. No branch, no loop: llvmpipe runs both sides anyway.
float shot(float lambda, uint h) {
    int column = int(h >> (32u - POISSON_COLUMN_BITS));
    float fraction = float(h & 0x3fffffu) * (1.0 / 4194304.0);
    float scaled = lambda * float(POISSON_STEPS);
    bool small = scaled < float(POISSON_ROWS - 2);
    float row = floor(scaled) + ((fraction < scaled - floor(scaled)) ? 1.0 : 0.0);
    float q = texelFetch(poisson_table, ivec2(column, small ? int(row) : POISSON_ROWS - 1), 0).r;
    return small ? q : max(floor(lambda + sqrt(lambda) * q + 0.5), 0.0);
}
vec4 camera_bgr(vec3 e, ivec2 p) {
    vec3 dn = e * 255.0;
#if NOISE
    uint h = mh_hash3(uint(p.x), uint(p.y), noise_seed);
    uint h2 = mh_hash(h + 0x9e3779b9u), h3 = mh_hash(h2 + 0x9e3779b9u);
    dn = vec3(shot(dn.r / dn_per_electron, h), shot(dn.g / dn_per_electron, h2),
              shot(dn.b / dn_per_electron, h3)) * dn_per_electron;
#endif
    vec3 q = clamp(floor(dn * gain + 0.5), 0.0, 255.0) / 255.0;
    return vec4(q.bgr, 1.0);
}
"""

_SCENE_FS_HEAD = """
// N_LIGHTS, ROOM, DIRECT and NOISE are compile-time constants: llvmpipe pays for a loop of uniform
// length, and for a branch or loop that no pixel of a block takes, as if every pixel took it. So
// the room's surfaces and the objects have separate shaders.
// DIRECT: no blur, so the camera image is written here (one pass); else the radiance, for pass 2.
uniform vec3 light_pos[N_LIGHTS + 1];
uniform float light_strength[N_LIGHTS + 1];  // scheduled intensity x LIGHT_POWER
// FLOOR_MAP: the floor's irradiance, shadows included, comes from a map drawn once per frame
uniform sampler2D light_map;
uniform vec2 room_xy;
uniform float ambient;
uniform float inv_falloff2;
uniform vec3 eye;
uniform uint texture_seed;
in vec3 v_world;
in vec3 v_normal;
flat in vec3 v_colour;
flat in int v_material;
flat in float v_label;
#if ROOM
in float v_irradiance;
#endif
layout(location = 0) out vec4 out_colour;
layout(location = 1) out float out_label;
#if DIRECT
layout(location = 2) out float out_value;
#endif
"""

_ROOM_FS_MAIN = """
float cell_value(vec2 p, float size, uint salt) {
    ivec2 c = ivec2(floor(p / size));
    return mh_unit(mh_hash3(uint(c.x + 100000), uint(c.y + 100000), texture_seed ^ salt));
}
#if FLOOR_MAP
float floor_irradiance() {
    // texel i holds the floor point i / (n - 1) of the way across (see _LIGHT_MAP_FS)
    vec2 n = vec2(textureSize(light_map, 0));
    vec2 uv = clamp(v_world.xy / room_xy, vec2(0.0), vec2(1.0));
    return texture(light_map, (uv * (n - 1.0) + 0.5) / n).r;
}
#endif
vec3 radiance() {
    vec3 albedo = v_colour;
    float e = v_irradiance;
    if (v_material == 1) {  // floor tiles of 0.5 m, grout lines, speckle
        vec2 q = fract(v_world.xy / 0.5);
        float grout = (min(min(q.x, 1.0 - q.x), min(q.y, 1.0 - q.y)) < 0.02) ? 0.55 : 1.0;
        albedo *= grout * (0.86 + 0.28 * cell_value(v_world.xy, 0.5, 17u))
                  * (0.9 + 0.2 * cell_value(v_world.xy, 0.04, 91u));
#if FLOOR_MAP
        e = floor_irradiance();
#endif
    } else if (v_material == 2) {  // wall panels of 1 m, a darker skirting board
        float panel = 0.93 + 0.14 * cell_value(vec2(v_world.x + v_world.y, 0.0), 1.0, 33u);
        albedo *= (v_world.z < 0.1) ? 0.45 : panel;
    }
    return albedo * e;
}
"""

_OBJECT_FS_MAIN = """
vec3 radiance() {
    if (v_material == 3) return v_colour;  // emissive light panel
    vec3 n = normalize(v_normal);
    if (dot(n, eye - v_world) < 0.0) n = -n;
    float e = ambient;
    for (int i = 0; i < N_LIGHTS; ++i) {
        vec3 d = light_pos[i] - v_world;
        float dist2 = max(dot(d, d), 1e-12);
        float cosine = max(dot(n, d) * inversesqrt(dist2), 0.0);
        e += light_strength[i] * cosine / (1.0 + dist2 * inv_falloff2);
    }
    return v_colour * e;
}
"""

_SCENE_FS_OUT = """
void main() {
    out_label = v_label / 255.0;
    vec3 e = radiance();
#if DIRECT
    out_value = max(max(e.r, e.g), e.b) * gain;
    out_colour = camera_bgr(e, ivec2(gl_FragCoord.xy));
#else
    out_colour = vec4(e, 1.0);
#endif
}
"""

_LIGHT_MAP_FS = """
// The floor's irradiance map over [0, x] x [0, y] (floor normal +z), the same sum over the lights
// as the scene shader's, each light dimmed by the figures' shadows. A figure's shadow is the
// capsule from its feet to the floor image of its head seen from the light, as wide as a body
// (0.17 m half-width at the feet, widening with the light's magnification), with soft edges;
// it keeps 15 % of the light.
uniform vec3 light_pos[N_LIGHTS + 1];
uniform float light_strength[N_LIGHTS + 1];
uniform float ambient;
uniform float inv_falloff2;
uniform vec4 shadow_caster[SHADOW_TARGETS + 1];  // x, y, height, height / 1.75; height 0 = absent
uniform vec2 room_xy;
uniform vec2 map_size;
out float out_irradiance;
float lit_by(vec3 l, vec2 p) {
    float lit = 1.0;
    for (int t = 0; t < SHADOW_TARGETS; ++t) {
        vec4 c = shadow_caster[t];
        float magnification = l.z / max(l.z - c.z, 0.05);
        vec2 axis = (l.xy + (c.xy - l.xy) * magnification) - c.xy;
        float s = clamp(dot(p - c.xy, axis) / max(dot(axis, axis), 1e-6), 0.0, 1.0);
        float r = 0.17 * c.w * mix(1.0, 0.7 * magnification, s);
        float d = length(p - c.xy - s * axis);
        lit *= (c.z > 0.0) ? 1.0 - 0.85 * (1.0 - smoothstep(0.6 * r, r, d)) : 1.0;
    }
    return lit;
}
void main() {
    vec2 p = (gl_FragCoord.xy - 0.5) / (map_size - 1.0) * room_xy;  // texel centres span the floor
    float e = ambient;
    for (int i = 0; i < N_LIGHTS; ++i) {
        vec3 d = light_pos[i] - vec3(p, 0.0);
        float dist2 = max(dot(d, d), 1e-12);
        float cosine = max(d.z * inversesqrt(dist2), 0.0);
        e += lit_by(light_pos[i], p) * light_strength[i] * cosine / (1.0 + dist2 * inv_falloff2);
    }
    out_irradiance = e;
}
"""

_POST_VS = """
#version 330
void main() {
    vec2 p = vec2((gl_VertexID == 1) ? 3.0 : -1.0, (gl_VertexID == 2) ? 3.0 : -1.0);
    gl_Position = vec4(p, 0.0, 1.0);
}
"""

_POST_FS_HEAD = """
// Pass 2 of the two-pass path (taken for blur): Gaussian blur of the radiance (radius 0: none),
// then the camera.
uniform sampler2D radiance;
uniform float blur_sigma;
layout(location = 0) out vec4 out_bgr;
layout(location = 1) out float out_value;
"""

_POST_MAIN = """
void main() {
    ivec2 p = ivec2(gl_FragCoord.xy);
    ivec2 size = textureSize(radiance, 0);
    vec3 acc = vec3(0.0);
    float wsum = 0.0;
    for (int dy = -BLUR_RADIUS; dy <= BLUR_RADIUS; ++dy)
        for (int dx = -BLUR_RADIUS; dx <= BLUR_RADIUS; ++dx) {
            float w = exp(-float(dx * dx + dy * dy) / (2.0 * blur_sigma * blur_sigma));
            acc += w * texelFetch(radiance, clamp(p + ivec2(dx, dy), ivec2(0), size - 1), 0).rgb;
            wsum += w;
        }
    vec3 e = acc / wsum;
    out_value = max(max(e.r, e.g), e.b) * gain;
    out_bgr = camera_bgr(e, p);
}
"""

POISSON_STEPS = 32       # table rows per electron of mean
POISSON_ROWS = 12 * POISSON_STEPS + 2  # Poisson rows for means 0 .. 12, then one normal row
POISSON_COLUMN_BITS = 10
POISSON_COLUMNS = 1 << POISSON_COLUMN_BITS  # quantiles per row


def poisson_table() -> np.ndarray:
    """(POISSON_ROWS, POISSON_COLUMNS) float32 quantile table. Row j < POISSON_ROWS - 1, column c:
    the smallest k with P(Poisson(j / POISSON_STEPS) <= k) > (c + 0.5) / POISSON_COLUMNS; the last
    row: the standard normal quantiles of the same probabilities."""
    from statistics import NormalDist
    lam = np.arange(POISSON_ROWS - 1, dtype=np.float64)[:, None] / POISSON_STEPS
    k = np.arange(64, dtype=np.float64)[None, :]
    log_fact = np.array([math.lgamma(v + 1) for v in range(64)])[None, :]
    with np.errstate(divide="ignore"):
        logp = np.where(lam > 0, k * np.log(np.maximum(lam, 1e-300)) - lam - log_fact,
                        np.where(k == 0, 0.0, -np.inf))
    cdf = np.cumsum(np.exp(logp), axis=1)
    q = (np.arange(POISSON_COLUMNS) + 0.5) / POISSON_COLUMNS
    rows = [np.searchsorted(row, q, side="right") for row in cdf]
    normal = NormalDist()
    rows.append(np.array([normal.inv_cdf(v) for v in q]))
    return np.stack(rows).astype(np.float32)


def _source(defines: dict, *pieces: str) -> str:
    lines = ["#version 330"] + [f"#define {k} {v}" for k, v in defines.items()]
    return "\n".join(lines) + "\n" + "\n".join(pieces)


def create_context():
    """A headless OpenGL 3.3 context through EGL, or :class:`SimulatorError` saying what is missing."""
    try:
        import moderngl
        return moderngl.create_standalone_context(backend="egl", require=330)
    except Exception as exc:  # moderngl raises plain Exception for a missing EGL/GL driver
        raise SimulatorError(
            f"cannot create a headless OpenGL context through EGL ({exc}); on Debian/Ubuntu install "
            "libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri (software rendering with llvmpipe)") from None


def _instance_rows(parts: list[Part]) -> np.ndarray:
    rows = np.zeros((len(parts), 21), np.float32)
    for i, p in enumerate(parts):
        rows[i, :16] = p.matrix.T.ravel()  # GLSL mat4 from four columns
        rows[i, 16:19] = p.colour
        rows[i, 19] = p.material
        rows[i, 20] = p.label
    return rows


@dataclass
class FrameSet:
    """One frame of every camera.

    images: per camera (H, W, 3) uint8 BGR, noisy as the camera would deliver it.
    intensity: (M,) float64 true intensity per camera (mean noise-free V before clipping, 1 = white).
    labels: per camera (H, W) uint8, 1 + target index where a target is seen, else 0 (if asked).
    depth: per camera (H, W) float64 camera-frame z in metres (if asked).
    """

    frame: int
    images: list
    intensity: np.ndarray
    labels: list | None = None
    depth: list | None = None


class _View:
    """Render targets and matrices of one camera. The direct pass writes the camera image, the
    label and V (0, 1, 2); with blur, the scene pass writes radiance and label and the post pass
    the camera image and V."""

    def __init__(self, ctx, cam: Camera):
        self.camera = cam
        size = (cam.width, cam.height)
        self.mvp = projection_matrix(cam).T.astype("f4").tobytes()
        self.label = ctx.texture(size, 1, dtype="f1")
        self.depth = ctx.depth_texture(size)
        self.image = ctx.texture(size, 4, dtype="f1")
        self.value = ctx.texture(size, 1, dtype="f4")
        self.direct_fbo = ctx.framebuffer([self.image, self.label, self.value], self.depth)
        self._ctx = ctx
        self.radiance = self.scene_fbo = self.post_fbo = None
        self.bgr = np.empty((cam.height, cam.width, 3), np.uint8)
        self.values = np.empty((cam.height, cam.width), np.float32)

    def two_pass_targets(self):
        if self.radiance is None:
            size = (self.camera.width, self.camera.height)
            self.radiance = self._ctx.texture(size, 4, dtype="f4")
            self.scene_fbo = self._ctx.framebuffer([self.radiance, self.label], self.depth)
            self.post_fbo = self._ctx.framebuffer([self.image, self.value])

    def release(self):
        for obj in (self.direct_fbo, self.scene_fbo, self.post_fbo, self.radiance, self.label, self.depth,
                    self.image, self.value):
            if obj is not None:
                obj.release()


class Renderer:
    """Renders the frames of a scenario from all of its cameras.

    ``cameras`` replaces the scenario's (the lighting-image generator places its own); their
    gains are then 1 unless :meth:`render` is given ``gains``.
    """

    def __init__(self, scenario: Scenario, cameras: list[Camera] | None = None, ctx=None):
        self.scenario = scenario
        self.cameras = cameras if cameras is not None else scenario.calibrated_cameras()
        self.gains = [c.gain for c in scenario.cameras] if cameras is None else [1.0] * len(self.cameras)
        if len(scenario.lights) > MAX_LIGHTS:
            raise SimulatorError(f"at most {MAX_LIGHTS} lights can be rendered, got {len(scenario.lights)}")
        self.ctx = ctx or create_context()
        self._own_ctx = ctx is None
        ctx = self.ctx
        self._programs = {}  # (kind, noise, blur radius) -> program, see _program
        self._vaos = {}      # (program key, mesh) -> vertex array
        table = poisson_table()
        self._poisson = ctx.texture((POISSON_COLUMNS, POISSON_ROWS), 1, table.tobytes(), dtype="f4")
        self._poisson.filter = (ctx.NEAREST, ctx.NEAREST)
        self._light_map = self._light_map_fbo = None
        if scenario.lights:
            # 2.5 cm texels over the floor (at most 512 per side); texel centres on the floor's edges
            size = tuple(min(512, math.ceil(v / 0.025)) + 1 for v in scenario.room.size[:2])
            self._light_map = ctx.texture(size, 1, dtype="f4")
            self._light_map_fbo = ctx.framebuffer([self._light_map])
        self.static = room_parts(scenario)
        capacity = {m: sum(p.mesh == m for p in self.static) + len(scenario.lights) for m in MESHES}
        for t in scenario.targets:
            for p in figure_parts(t, t.path[0][0], scenario.scenario.fps):
                capacity[p.mesh] += 1
        self._meshes = {}
        for name in MESHES:
            verts, idx = MESH_BUILDERS[name]()
            inst = ctx.buffer(reserve=max(1, capacity[name]) * 21 * 4, dynamic=True)
            self._meshes[name] = (ctx.buffer(verts.tobytes()), ctx.buffer(idx.tobytes()), inst)
        self._views = [_View(ctx, c) for c in self.cameras]

    def _program(self, kind: str, noise: bool, blur_radius: int = 0):
        """kind: "room" / "objects" (pass 1 writing the camera image), "room-radiance" /
        "objects-radiance" (pass 1 of the two-pass path), "post" (pass 2) or "light_map"."""
        key = (kind, noise, blur_radius)
        if key not in self._programs:
            defines = {"N_LIGHTS": len(self.scenario.lights), "FLOOR_MAP": int(self._light_map is not None),
                       "SHADOW_TARGETS": len(self.scenario.targets), "ROOM": int(kind.startswith("room")),
                       "DIRECT": int(not kind.endswith("radiance")),
                       "NOISE": int(noise), "BLUR_RADIUS": blur_radius, "POISSON_STEPS": POISSON_STEPS,
                       "POISSON_ROWS": POISSON_ROWS, "POISSON_COLUMN_BITS": f"{POISSON_COLUMN_BITS}u"}
            if kind == "light_map":
                prog = self.ctx.program(vertex_shader=_POST_VS, fragment_shader=_source(defines, _LIGHT_MAP_FS))
            elif kind == "post":
                prog = self.ctx.program(vertex_shader=_POST_VS, fragment_shader=_source(
                    defines, _HASH, _CAMERA, _POST_FS_HEAD, _POST_MAIN))
            else:
                main = _ROOM_FS_MAIN if kind.startswith("room") else _OBJECT_FS_MAIN
                prog = self.ctx.program(vertex_shader=_source(defines, _SCENE_VS), fragment_shader=_source(
                    defines, _HASH, _CAMERA, _SCENE_FS_HEAD, main, _SCENE_FS_OUT))
            # uniforms that a variant does not use are compiled away (no lights: no fall-off)
            values = {"inv_falloff2": 1.0 / LIGHT_FALLOFF_M ** 2, "radiance": 0, "poisson_table": 1,
                      "light_map": 2, "room_xy": tuple(self.scenario.room.size[:2]),
                      "texture_seed": int(self.scenario.scenario.seed) & 0xFFFFFFFF}
            if self._light_map is not None:
                values["map_size"] = tuple(float(v) for v in self._light_map.size)
            for name, value in values.items():
                if name in prog:
                    prog[name].value = value
            self._programs[key] = prog
        return self._programs[key]

    def _vao(self, prog, mesh: str):
        key = (id(prog), mesh)
        if key not in self._vaos:
            vbo, ibo, inst = self._meshes[mesh]
            self._vaos[key] = self.ctx.vertex_array(prog, [
                (vbo, "3f 3f", "in_pos", "in_normal"),
                (inst, "4f 4f 4f 4f 3f 1f 1f/i", "m0", "m1", "m2", "m3", "in_colour", "in_material", "in_label"),
            ], ibo, skip_errors=True)  # attributes a variant does not use are compiled away
        return self._vaos[key]

    def close(self):
        for v in self._views:
            v.release()
        for vao in self._vaos.values():
            vao.release()
        for buffers in self._meshes.values():
            for b in buffers:
                b.release()
        for prog in self._programs.values():
            prog.release()
        self._poisson.release()
        if self._light_map is not None:
            self._light_map_fbo.release()
            self._light_map.release()
        if self._own_ctx:
            self.ctx.release()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _upload(self, parts: list[Part]) -> dict[str, int]:
        counts = {}
        for name, (_, _, inst) in self._meshes.items():
            rows = _instance_rows([p for p in parts if p.mesh == name])
            if rows.nbytes > inst.size:
                inst.orphan(rows.nbytes)
            if len(rows):
                inst.write(rows.tobytes())
            counts[name] = len(rows)
        return counts

    @staticmethod
    def _set_camera(prog, gain: float, noise: float, seed: int):
        prog["gain"].value = float(gain)
        if "dn_per_electron" in prog:
            prog["dn_per_electron"].value = NOISE_DN_PER_ELECTRON * noise
            prog["noise_seed"].value = seed

    def _draw(self, frame: int, two_pass: bool, light_scale: float, ambient: float | None, gains, noise: float,
              extra_parts) -> None:
        """Pass 1 for every camera: the camera images directly, or (``two_pass``) the radiance."""
        ctx, sc = self.ctx, self.scenario.scenario
        parts = self.static + dynamic_parts(self.scenario, frame, light_scale) + list(extra_parts or [])
        counts = self._upload(parts)
        suffix = "-radiance" if two_pass else ""
        # objects first: the room behind them then fails the depth test early
        programs = [(self._program("objects" + suffix, noise > 0), [m for m in MESHES if m not in ROOM_MESHES]),
                    (self._program("room" + suffix, noise > 0), list(ROOM_MESHES))]
        ambient = self.scenario.room.ambient if ambient is None else ambient
        lights = self.scenario.lights
        for prog, _ in programs:
            _write_array(prog, "light_pos", [l.position for l in lights])
            _write_array(prog, "light_strength", [l.intensity(frame) * light_scale * LIGHT_POWER for l in lights])
            if "ambient" in prog:
                prog["ambient"].value = ambient
        if self._light_map is not None:
            self._draw_light_map(frame, light_scale, ambient)
            self._light_map.use(2)
        self._poisson.use(1)
        # The projection flips y (image rows run down), which turns counter-clockwise faces clockwise.
        ctx.front_face = "cw"
        ctx.enable(ctx.DEPTH_TEST | ctx.CULL_FACE)
        for m, view in enumerate(self._views):
            if two_pass:
                view.two_pass_targets()
            fbo = view.scene_fbo if two_pass else view.direct_fbo
            fbo.use()
            fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
            for prog, meshes in programs:
                prog["mvp"].write(view.mvp)
                if "eye" in prog:  # compiled away where no light shades the normals
                    prog["eye"].value = tuple(view.camera.centre)
                if not two_pass:
                    self._set_camera(prog, gains[m], noise, _noise_seed(sc.seed, frame, m))
                for name in meshes:
                    if counts[name]:
                        self._vao(prog, name).render(instances=counts[name])
        ctx.disable(ctx.DEPTH_TEST | ctx.CULL_FACE)

    def _draw_light_map(self, frame: int, light_scale: float, ambient: float) -> None:
        prog = self._program("light_map", False)
        lights = self.scenario.lights
        _write_array(prog, "light_pos", [l.position for l in lights])
        _write_array(prog, "light_strength", [l.intensity(frame) * light_scale * LIGHT_POWER for l in lights])
        prog["ambient"].value = ambient
        casters = np.zeros((len(self.scenario.targets), 4), np.float32)
        if self.scenario.room.shadows:
            for i, t in enumerate(self.scenario.targets):
                p = t.position(frame)
                if p is not None:
                    casters[i] = (p[0], p[1], t.height, t.height / 1.75)
        _write_array(prog, "shadow_caster", casters)
        key = (id(prog), "fullscreen")
        if key not in self._vaos:
            self._vaos[key] = self.ctx.vertex_array(prog, [])
        self._light_map_fbo.use()
        self._vaos[key].render(vertices=3)

    def _camera_pass(self, frame: int, gains, noise: float, blur_radius: int) -> None:
        """Pass 2 for every camera: blur (radius 0: none) of the radiance, then the camera."""
        ctx, sc = self.ctx, self.scenario.scenario
        post = self._program("post", noise > 0, blur_radius)
        post["blur_sigma"].value = max(sc.blur_sigma_px, 1e-3)
        key = (id(post), "fullscreen")
        if key not in self._vaos:
            self._vaos[key] = ctx.vertex_array(post, [])
        self._poisson.use(1)
        for m, view in enumerate(self._views):
            view.post_fbo.use()
            view.radiance.use(0)
            self._set_camera(post, gains[m], noise, _noise_seed(sc.seed, frame, m))
            self._vaos[key].render(vertices=3)

    def render(self, frame: int, *, labels: bool = False, depth: bool = False, light_scale: float = 1.0,
               ambient: float | None = None, gains: list[float] | None = None, noise_gain: float | None = None,
               extra_parts: list[Part] | None = None, two_pass: bool = False) -> FrameSet:
        """Render ``frame`` from every camera.

        ``light_scale`` multiplies every scheduled light intensity, ``ambient`` replaces the
        room's ambient, ``gains`` the cameras' gains and ``noise_gain`` the scenario's;
        ``extra_parts`` are drawn too. ``labels`` and ``depth`` also read back the target-label
        and depth images. Without blur one pass draws the camera images; ``two_pass`` forces the
        path that blur takes (radiance first, then the camera), which gives the same images.
        """
        sc = self.scenario.scenario
        gains = self.gains if gains is None else gains
        noise = sc.noise_gain if noise_gain is None else noise_gain
        blur_radius = int(math.ceil(3 * sc.blur_sigma_px)) if sc.blur_sigma_px > 0 else 0
        two_pass = two_pass or blur_radius > 0
        self._draw(frame, two_pass, light_scale, ambient, gains, noise, extra_parts)
        if two_pass:
            self._camera_pass(frame, gains, noise, blur_radius)
        images, intensity, label_images, depths = [], np.zeros(len(self._views)), [], []
        for m, view in enumerate(self._views):
            out, value_at = (view.post_fbo, 1) if two_pass else (view.direct_fbo, 2)
            out.read_into(view.bgr, components=3, alignment=1)
            out.read_into(view.values, components=1, attachment=value_at, alignment=1, dtype="f4")
            images.append(view.bgr.copy())
            intensity[m] = float(view.values.mean(dtype=np.float64))
            scene_fbo = view.scene_fbo if two_pass else view.direct_fbo
            if labels:
                img = np.empty((view.camera.height, view.camera.width), np.uint8)
                scene_fbo.read_into(img, components=1, attachment=1, alignment=1)
                label_images.append(img)
            if depth:
                d = np.empty((view.camera.height, view.camera.width), np.float32)
                scene_fbo.read_into(d, components=1, attachment=-1, alignment=1, dtype="f4")
                depths.append(depth_to_z(d))
        return FrameSet(frame, images, intensity, label_images if labels else None, depths if depth else None)


def _write_array(prog, name: str, rows) -> None:
    """Write a uniform array, padded with zeros to its declared length (the arrays carry one spare
    element so that none has length zero)."""
    if name not in prog:  # compiled away by this variant
        return
    uniform = prog[name]
    rows = np.asarray(rows, np.float32).reshape(len(rows), -1)
    out = np.zeros((uniform.array_length, rows.shape[1]), np.float32)
    out[:len(rows)] = rows
    uniform.write(out.tobytes())


def _noise_seed(seed: int, frame: int, camera: int) -> int:
    """A 32-bit noise seed per (scenario seed, frame, camera): noise never repeats between them."""
    ss = np.random.SeedSequence([int(seed), int(frame), int(camera)])
    return int(ss.generate_state(1, dtype=np.uint32)[0])
