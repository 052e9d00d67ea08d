"""The simulator against the camera model and exact ground truth, on a tiny scenario (2 cameras at
160x120, a few frames)."""

import math
import tomllib

import cv2
import numpy as np
import pytest

from mhtrack.simulator import scene
from mhtrack.simulator.render import (INSUFFICIENT_BELOW, NOISE_DN_PER_ELECTRON, SATURATED_ABOVE, Renderer,
                                      lighting_label, poisson_table)
from mhtrack.simulator.scenario import ScenarioError, loads_scenario

pytestmark = pytest.mark.render

W, H = 160, 120


def tiny(targets: str = "", lights: str = "", scenario: str = "", room: str = "", cameras: str = "") -> str:
    cameras = cameras or f"""
[[camera]]
name = "cam0"
resolution = [{W}, {H}]
position = [0.15, 0.2, 2.85]
look_at = [2.0, 2.1, 0.8]
hfov_deg = 78.0
[[camera]]
name = "cam1"
resolution = [{W}, {H}]
position = [3.8, 3.85, 2.8]
look_at = [1.9, 1.8, 0.7]
hfov_deg = 84.0
"""
    lights = lights or """
[[light]]
position = [2.0, 2.0, 2.9]
schedule = [[0, 1.0]]
"""
    return f"""
[scenario]
name = "tiny"
frames = 6
fps = 25
seed = 11
noise_gain = 0.0
{scenario}
[room]
size = [4.0, 4.0, 3.0]
tracking_area = [0.5, 0.5, 3.5, 3.5]
{room}
{cameras}
{lights}
{targets}
"""


TWO_TARGETS = """
[[target]]
id = 7
shirt = [210, 50, 40]
trousers = [30, 40, 150]
height = 1.8
path = [[0, 1.2, 1.3], [5, 1.45, 1.3]]
[[target]]
id = 9
shirt = [40, 190, 60]
trousers = [60, 60, 60]
skin = [150, 110, 90]
height = 1.6
path = [[1, 1.0, 2.8], [5, 1.2, 2.8]]
"""


@pytest.fixture(scope="module")
def two_targets():
    sc = loads_scenario(tiny(TWO_TARGETS))
    with Renderer(sc) as r:
        yield sc, r


# scenario format ----------------------------------------------------------------------------

ISSUE_EXAMPLE = """
[scenario]
name = "four_targets"
frames = 600          # number of frames
fps = 25
seed = 7              # all randomness (noise) derives from it
noise_gain = 1.0      # 0 = no noise; 1 = the default Poisson noise level
[room]
size = [6.0, 6.0, 3.0]                  # floor from (0,0) to (x,y); ceiling height
tracking_area = [0.5, 0.5, 5.5, 5.5]    # xmin, ymin, xmax, ymax
[[camera]]
name = "cam0"
resolution = [752, 480]
position = [0.1, 0.1, 2.9]
look_at = [3.0, 3.0, 0.9]
hfov_deg = 80.0
[[light]]
position = [3.0, 3.0, 2.95]
schedule = [[0, 1.0], [999, 1.0], [1000, 0.15]]   # [frame, intensity], linear between keys
[[target]]
id = 1
shirt = [200, 40, 40]       # RGB 0-255
trousers = [40, 40, 140]
skin = [200, 160, 130]      # optional
height = 1.75
path = [[0, 1.0, 1.0], [120, 4.0, 1.0], [300, 4.0, 4.5]]
"""


def test_the_issue_example_parses_with_its_values():
    sc = loads_scenario(ISSUE_EXAMPLE)
    assert (sc.scenario.name, sc.scenario.frames, sc.scenario.fps, sc.scenario.seed) == ("four_targets", 600, 25, 7)
    cam = sc.cameras[0].camera()
    assert (cam.width, cam.height) == (752, 480)
    assert cam.K[0, 0] == pytest.approx(376 / math.tan(math.radians(40)))
    np.testing.assert_allclose(cam.centre, [0.1, 0.1, 2.9], atol=1e-12)
    light = sc.lights[0]
    assert [light.intensity(f) for f in (0, 500, 999, 999.5, 1000, 5000)] == pytest.approx(
        [1.0, 1.0, 1.0, 0.575, 0.15, 0.15])
    t = sc.targets[0]
    assert t.position(60) == pytest.approx([2.5, 1.0])
    assert t.position(210) == pytest.approx([4.0, 2.75])
    assert t.position(301) is None and t.position(-1) is None


@pytest.mark.parametrize("change, key", [
    (("frames = 6", "framez = 6"), "scenario.framez: unknown key (did you mean 'frames'?)"),
    (("noise_gain = 0.0", "noise_gain = -1.0"), "scenario.noise_gain: must be in [0.0, inf]"),
    (('name = "cam1"', 'name = "cam0"'), "camera[1].name: duplicate camera name 'cam0'"),
    (("hfov_deg = 84.0", "hfov_deg = 200.0"), "camera[1].hfov_deg: must be in [1.0, 170.0]"),
    (("position = [3.8, 3.85, 2.8]", "position = [3.8, 4.85, 2.8]"), "camera[1].position: [3.8, 4.85, 2.8] lies outside"),
    (('name = "cam1"\n', ''), "camera[1].name: required key is missing"),
    (("shirt = [40, 190, 60]", "shirt = [40, 290, 60]"), "target[1].shirt[1]: must be in [0, 255]"),
    (("[1, 1.0, 2.8], [5, 1.2, 2.8]", "[5, 1.0, 2.8], [5, 1.2, 2.8]"), "target[1].path: frames must be strictly"),
    (("[1, 1.0, 2.8]", "[1, 1.0]"), "target[1].path[0]: expected [frame, x, y]"),
    (("[5, 1.2, 2.8]", "[5, 1.2, 4.9]"), "target[1].path[1]: (1.2, 4.9) lies outside the room floor"),
    (("id = 9", "id = 7"), "target[1].id: duplicate target id 7"),
    (("schedule = [[0, 1.0]]", "schedule = [[0, -1.0]]"), "light[0].schedule: intensities must be >= 0"),
    (("[room]", "[rooms]"), "rooms: unknown section"),
    (("height = 1.6", "height = \"tall\""), "target[1].height: expected a number, got str 'tall'"),
])
def test_invalid_scenarios_name_the_key(change, key):
    text = tiny(TWO_TARGETS)
    assert change[0] in text
    with pytest.raises(ScenarioError) as info:
        loads_scenario(text.replace(change[0], change[1], 1), "bad.toml")
    assert key in str(info.value) and str(info.value).startswith("bad.toml: ")


# geometry against the camera model ----------------------------------------------------------

def _room_hit_z(cam, pixels, size) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame z where the rays of ``pixels`` leave the room box [0, size] (analytic), and
    whether that point lies on the floor or a wall (not the ceiling, where the light panels hang)."""
    d = cam.pixel_rays(pixels)
    c = cam.centre
    with np.errstate(divide="ignore", invalid="ignore"):
        bounds = np.where(d > 0, np.asarray(size), 0.0)
        t = np.where(np.abs(d) > 1e-12, (bounds - c) / d, np.inf).min(axis=-1)
    points = c + t[..., None] * d
    return cam.to_camera(points)[..., 2], points[..., 2] < size[2] - 0.1


def test_rendered_depth_is_the_camera_model_at_opencv_pixel_centres():
    sc = loads_scenario(tiny(room="furniture = false"))
    with Renderer(sc) as r:
        fs = r.render(0, depth=True)
    jj, ii = np.mgrid[0:H, 0:W]
    for cam, z in zip(r.cameras, fs.depth):
        errors = []
        # OpenCV: pixel (i, j) is centred on (i, j); a half-pixel slip along either axis must show
        for du, dv in ((0.0, 0.0), (0.5, 0.0), (0.0, 0.5)):
            px = np.stack([ii + du, jj + dv], axis=-1).astype(np.float64)
            expected, on_walls = _room_hit_z(cam, px, sc.room.size)
            errors.append(np.abs(z[on_walls] - expected[on_walls]) / expected[on_walls])
            assert on_walls.mean() > 0.5
        assert errors[0].max() < 2e-4, errors[0].max()
        assert np.median(errors[1]) > 5 * errors[0].max() and np.median(errors[2]) > 5 * errors[0].max()


def test_two_cameras_see_the_same_point_where_the_calibration_says(two_targets):
    sc, r = two_targets
    fs = r.render(3, depth=True)
    (a, b), (za, zb), (ia, ib) = r.cameras, fs.depth, fs.images
    jj, ii = np.mgrid[0:H, 0:W]
    rays = a.pixel_rays(np.stack([ii, jj], axis=-1).astype(np.float64))
    # depth is the camera-frame z; the ray's z component in camera a's frame scales it to a distance
    dist = za / (rays @ a.R.T)[..., 2]
    world = a.centre + dist[..., None] * rays
    uv, front = b.project(world)
    pix = np.round(uv).astype(int)
    valid = front & (za < 50) & b.in_image(pix)
    pb = pix[valid]
    expected = b.to_camera(world[valid])[..., 2]
    # 1/z is linear across a triangle on the screen: interpolate b's depth at the sub-pixel point
    inv = cv2.remap((1 / zb).astype(np.float32), uv[valid][:, 0].astype(np.float32).reshape(-1, 1),
                    uv[valid][:, 1].astype(np.float32).reshape(-1, 1), cv2.INTER_LINEAR).ravel()
    agree = np.abs(1 / inv - expected) < 0.005 * expected
    assert valid.sum() > 2000 and agree.mean() > 0.7, (valid.sum(), agree.mean())
    # Lambertian shading does not depend on the view: the same point has the same colour in both.
    ca = ia[valid][agree].astype(int)
    cb = ib[pb[agree, 1], pb[agree, 0]].astype(int)
    assert np.median(np.abs(ca - cb)) <= 6
    # and a point of a target seen by camera a lands on that target in camera b, where unoccluded
    fs_l = r.render(3, labels=True, depth=True)
    la, lb = fs_l.labels
    on_target = (la[valid] > 0) & agree
    assert on_target.sum() > 20
    assert np.mean(lb[pb[on_target, 1], pb[on_target, 0]] == la[valid][on_target]) > 0.9


def _hull_mask(cam, corners) -> np.ndarray:
    uv, front = cam.project(corners)
    assert front.all()
    mask = np.zeros((cam.height, cam.width), np.uint8)
    hull = cv2.convexHull(np.round(uv).astype(np.int32))
    cv2.fillConvexPoly(mask, hull, 1)
    return mask


@pytest.mark.parametrize("frame", [1, 3, 5])
def test_silhouettes_lie_inside_the_projected_ground_truth_box_and_fill_it(two_targets, frame):
    sc, r = two_targets
    fs = r.render(frame, labels=True)
    for m, cam in enumerate(r.cameras):
        for k, t in enumerate(sc.targets):
            silhouette = fs.labels[m] == k + 1
            assert silhouette.sum() > 30
            # the figure's own tight box, aligned with its heading, bounds every rendered pixel
            tight = _hull_mask(cam, scene.figure_box(t, frame, sc.scenario.fps))
            grown = cv2.dilate(tight, np.ones((3, 3), np.uint8)).astype(bool)
            assert silhouette[~grown].sum() <= 0.005 * silhouette.sum()
            assert silhouette.sum() >= 0.25 * tight.sum()
            # the tracker's target box (0.2 x 0.3 m, the target's height) on the ground-truth position:
            # the figure fills much of it and most of the figure lies inside it
            x, y = t.position(frame)
            corners = np.array([[x + dx, y + dy, z] for dx in (-0.1, 0.1) for dy in (-0.15, 0.15)
                                for z in (0.0, t.height)])
            target_box = _hull_mask(cam, corners).astype(bool)
            assert (silhouette & target_box).sum() >= 0.5 * target_box.sum()
            assert (silhouette & target_box).sum() >= 0.75 * silhouette.sum()
            # the head top projects where the silhouette begins; the footprint centre lies above
            # the lowest pixel of the figure, which no lower than its box's floor corners
            rows = np.nonzero(silhouette.any(axis=1))[0]
            (uf, vf), (uh, vh) = cam.project(np.array([[x, y, 0.0], [x, y, t.height]]))[0]
            floor_v = cam.project(scene.figure_box(t, frame, sc.scenario.fps))[0][::2, 1]
            assert abs(rows[0] - vh) < 0.1 * (rows[-1] - rows[0]) + 2
            assert vf - 2 <= rows[-1] <= floor_v.max() + 2
            cols = np.nonzero(silhouette[rows[len(rows) // 2]])[0]
            assert cols.min() - 2 <= (uf + uh) / 2 <= cols.max() + 2


def test_figures_are_articulated_and_sized_like_the_target_box():
    sc = loads_scenario(tiny(TWO_TARGETS))
    t = sc.targets[0]
    boxes = [scene.figure_box(t, f, 25.0) for f in np.linspace(0, 5, 11)]
    for f, corners in zip(np.linspace(0, 5, 11), boxes):
        top = corners[:, 2].max()
        assert t.height - 0.08 <= top <= t.height + 1e-9 and corners[:, 2].min() == pytest.approx(0, abs=0.01)
        centre = corners.mean(axis=0)[:2]
        assert np.linalg.norm(centre - t.position(f)) < 0.15
        lateral = np.linalg.norm(corners[2] - corners[0])  # box edge along the body's width
        assert 0.4 < lateral < 0.6
    # legs and arms swing while walking: the parts move relative to the body
    legs = [scene.figure_parts(t, f, 25.0)[0].matrix[:3, 2] for f in (0.0, 1.0, 2.0)]
    assert not np.allclose(legs[0], legs[1], atol=1e-3) or not np.allclose(legs[1], legs[2], atol=1e-3)
    standing = loads_scenario(tiny("""
[[target]]
id = 1
path = [[0, 2.0, 2.0], [5, 2.0, 2.0]]
"""))
    p = scene.figure_parts(standing.targets[0], 3, 25.0)
    np.testing.assert_allclose(p[0].matrix[:3, 2], [0, 0, -(0.5 * 1.75 - 0.06)], atol=1e-12)


# lighting -------------------------------------------------------------------------------------

def test_light_schedule_changes_the_mean_intensity_as_scheduled():
    lights = """
[[light]]
position = [1.2, 1.5, 2.9]
schedule = [[0, 0.5], [2, 0.5], [3, 0.1], [5, 0.3]]
[[light]]
position = [2.8, 2.5, 2.9]
schedule = [[0, 0.5], [2, 0.5], [3, 0.1], [5, 0.3]]
"""
    sc = loads_scenario(tiny(lights=lights, room="ambient = 0.03"))
    with Renderer(sc) as r:
        fs = {f: r.render(f) for f in (0, 3, 4, 5)}
    for m in range(2):
        true = {f: fs[f].intensity[m] for f in fs}
        mean = {f: fs[f].images[m].astype(np.float64).mean() for f in fs}
        # everything is linear in the scheduled intensity: I(4) = 0.4 lies half-way, I(5) = 0.6 at 0.5
        assert (true[4] - true[3]) / (true[0] - true[3]) == pytest.approx(0.25, abs=1e-3)
        assert (true[5] - true[3]) / (true[0] - true[3]) == pytest.approx(0.5, abs=1e-3)
        assert (mean[5] - mean[3]) / (mean[0] - mean[3]) == pytest.approx(0.5, abs=0.03)
        assert mean[0] > 2.5 * mean[3]
        # the true intensity is the mean V of the noise-free image (no pixel clips here)
        for f in fs:
            v = fs[f].images[m].max(axis=2).astype(np.float64) / 255
            assert v.max() < 1 and v.mean() == pytest.approx(true[f], abs=2e-3)
        assert lighting_label(true[0]) == "good" and lighting_label(true[3]) == "insufficient"


def test_room_shading_is_the_lighting_model():
    # irradiance = image under the lights / image under unit ambient light (the albedo), compared
    # with E = sum 2 I cos / (1 + (d / 2.5 m)^2) computed here at each pixel's surface point
    lights = """
[[light]]
position = [1.2, 1.0, 2.9]
schedule = [[0, 0.5]]
[[light]]
position = [3.1, 2.6, 2.4]
schedule = [[0, 0.3]]
"""
    sc = loads_scenario(tiny(lights=lights, room="furniture = false\nshadows = false"))
    with Renderer(sc) as r:
        lit = r.render(0, ambient=0.0, depth=True)
        albedo = r.render(0, ambient=1.0, light_scale=0.0)
    size = np.array(sc.room.size)
    jj, ii = np.mgrid[0:H, 0:W]
    for cam, img, alb, z in zip(r.cameras, lit.images, albedo.images, lit.depth):
        rays = cam.pixel_rays(np.stack([ii, jj], axis=-1).astype(np.float64))
        p = cam.centre + (z / (rays @ cam.R.T)[..., 2])[..., None] * rays
        # the inward normal of the room surface each point lies on
        n = np.zeros_like(p)
        for axis in range(3):
            n[..., axis] = np.where(np.abs(p[..., axis]) < 1e-3, 1.0,
                                    np.where(np.abs(p[..., axis] - size[axis]) < 1e-3, -1.0, 0.0))
        on_one = (np.abs(n).sum(axis=-1) == 1) & (alb.min(axis=2) > 60) & (img.max(axis=2) < 250)
        expected = np.zeros(p.shape[:2])
        for light in sc.lights:
            d = np.asarray(light.position) - p
            dist2 = (d * d).sum(axis=-1)
            cos = np.maximum((n * d).sum(axis=-1) / np.sqrt(dist2), 0)
            expected += 2.0 * light.intensity(0) * cos / (1 + dist2 / 2.5 ** 2)
        measured = img[on_one].astype(np.float64).mean(axis=1) / alb[on_one].astype(np.float64).mean(axis=1)
        rel = np.abs(measured - expected[on_one]) / expected[on_one]
        assert on_one.sum() > 0.5 * H * W
        # floor from the light map, walls and ceiling lit per vertex of their grids
        assert np.median(rel) < 0.01 and np.percentile(rel, 99) < 0.06, (np.median(rel), np.percentile(rel, 99))


def test_figures_cast_shadows_on_the_floor_only():
    with Renderer(loads_scenario(tiny(TWO_TARGETS))) as r:
        lit = r.render(3, labels=True, depth=True)
    with Renderer(loads_scenario(tiny(TWO_TARGETS, room="shadows = false"))) as r:
        unlit = r.render(3)
    jj, ii = np.mgrid[0:H, 0:W]
    for cam, a, b, z in zip(r.cameras, lit.images, unlit.images, lit.depth):
        diff = a.astype(int) - b.astype(int)
        assert diff.max() <= 0  # a shadow only takes light away
        dark = (diff < -3).any(axis=2)
        assert dark.sum() > 50
        rays = cam.pixel_rays(np.stack([ii, jj], axis=-1).astype(np.float64))
        world = cam.centre + (z / (rays @ cam.R.T)[..., 2])[..., None] * rays
        assert np.abs(world[dark][:, 2]).max() < 0.01  # on the floor
        feet = np.array([t.position(3) for t in r.scenario.targets])
        near = np.linalg.norm(world[dark][:, None, :2] - feet[None], axis=2).min(axis=1)
        assert near.max() < 3.0


def test_a_scene_without_lights_has_only_the_ambient_light():
    sc = loads_scenario(tiny(TWO_TARGETS, lights="# no lights", room="ambient = 0.4"))
    with Renderer(sc) as r:
        fs = r.render(2, labels=True)
    for img, label in zip(fs.images, fs.labels):
        # Lambertian under uniform ambient light: the floor's mean albedo 0.55 (tiles vary around it)
        floor = img[label == 0][:, 1].astype(np.float64) / 255
        assert 0.4 * 0.3 < np.median(floor) < 0.4 * 0.75
    assert np.all(fs.intensity < 0.4)


def test_lighting_labels_follow_the_documented_thresholds():
    assert [lighting_label(v) for v in (0.0, INSUFFICIENT_BELOW - 1e-6, INSUFFICIENT_BELOW, 0.4,
                                        SATURATED_ABOVE, SATURATED_ABOVE + 1e-6, 3.0)] == \
        ["insufficient", "insufficient", "good", "good", "good", "saturated", "saturated"]


def test_blur_is_a_gaussian_of_the_sharp_image():
    dim = "schedule = [[0, 0.6]]"  # nothing clips: blur of the radiance = blur of the image
    sharp_sc = loads_scenario(tiny(TWO_TARGETS).replace("schedule = [[0, 1.0]]", dim))
    blur_sc = loads_scenario(tiny(TWO_TARGETS, scenario="blur_sigma_px = 1.2").replace("schedule = [[0, 1.0]]", dim))
    with Renderer(sharp_sc) as r:
        sharp = r.render(2)
    with Renderer(blur_sc) as r:
        blurred = r.render(2)
    for a, b in zip(sharp.images, blurred.images):
        assert a.max() < 255
        reference = cv2.GaussianBlur(a.astype(np.float32), (9, 9), 1.2, borderType=cv2.BORDER_REPLICATE)
        diff = np.abs(b.astype(np.float32) - reference)
        assert np.percentile(diff, 99) <= 1.5 and diff.max() <= 3
        assert np.abs(b.astype(np.float32) - a).mean() > 1.0  # it did blur
    np.testing.assert_allclose(sharp.intensity, blurred.intensity, rtol=0.01)


def test_one_pass_and_two_pass_rendering_give_the_same_images():
    sc = loads_scenario(tiny(TWO_TARGETS).replace("noise_gain = 0.0", "noise_gain = 1.0"))
    with Renderer(sc) as r:
        one = r.render(3, labels=True)
        two = r.render(3, labels=True, two_pass=True)
    for a, b in zip(one.images, two.images):
        # the same noise per pixel; float rounding between the passes may move a rare pixel a level
        assert np.mean(a != b) < 0.002 and np.abs(a.astype(int) - b).max() <= 1
    for a, b in zip(one.labels, two.labels):
        assert np.array_equal(a, b)
    np.testing.assert_allclose(one.intensity, two.intensity, rtol=2e-3)


# camera noise -------------------------------------------------------------------------------

def test_poisson_table_holds_the_inverse_cdf():
    table = poisson_table()
    for row in (0, 1, 32, 100, 383):
        lam = row / 32
        k = np.arange(80)
        pmf = np.exp(k * math.log(lam) - lam - np.array([math.lgamma(v + 1) for v in k])) if lam else (k == 0) * 1.0
        counts = np.bincount(table[row].astype(int), minlength=80)[:80] / table.shape[1]
        assert np.abs(counts - pmf).max() <= 1.0 / table.shape[1] + 1e-12
    normal = table[-1]  # standard normal quantiles for the means above the table
    assert np.all(np.diff(normal) > 0) and np.allclose(normal, -normal[::-1], atol=1e-5)
    assert abs(normal.mean()) < 1e-6 and normal.std() == pytest.approx(1.0, abs=0.01)
    assert np.mean(np.abs(normal) < 1) == pytest.approx(0.6827, abs=0.002)


def test_shot_noise_has_poisson_statistics_and_derives_from_the_seed():
    sc = loads_scenario(tiny(scenario="", room="furniture = false"))
    with Renderer(sc) as r:
        clean = r.render(0, noise_gain=0.0).images[0].astype(np.float64)
        gain, noise_gain = 1.5, 4.0
        noisy = [r.render(f, noise_gain=noise_gain, gains=[gain, gain]).images[0].astype(np.float64)
                 for f in (0, 1)]
        again = r.render(0, noise_gain=noise_gain, gains=[gain, gain]).images[0]
        clean_gain = r.render(0, noise_gain=0.0, gains=[gain, gain]).images[0].astype(np.float64)
    assert np.array_equal(again, noisy[0].astype(np.uint8))  # deterministic from the seed
    assert not np.array_equal(noisy[0], noisy[1])  # and different in every frame
    k = NOISE_DN_PER_ELECTRON * noise_gain
    for lo, hi in ((30, 60), (60, 100), (100, 160)):
        sel = (clean >= lo) & (clean < hi) & (clean_gain < 250)
        assert sel.sum() > 300
        residual = noisy[0][sel] - clean_gain[sel]
        expected_var = gain * k * clean_gain[sel].mean() + 1 / 6  # shot noise + two quantisations
        assert abs(residual.mean()) < 0.25
        assert residual.var() == pytest.approx(expected_var, rel=0.12)


def test_dark_pixels_get_exact_poisson_counts():
    sc = loads_scenario(tiny(lights="", room="ambient = 0.05\nfurniture = false").replace(
        "schedule = [[0, 1.0]]", "schedule = [[0, 0.0]]"))
    noise_gain = 1.0 / NOISE_DN_PER_ELECTRON  # one grey level per electron
    with Renderer(sc) as r:
        clean = r.render(0, noise_gain=0.0).images[0].astype(np.float64)
        noisy = np.stack([r.render(f, noise_gain=noise_gain).images[0] for f in range(8)]).astype(np.float64)
    sel = np.broadcast_to(clean == 3, noisy.shape)
    values = noisy[sel]
    assert values.size > 2000
    # the noise-free values behind a grey level of 3 lie in [2.5, 3.5): Poisson counts of that mean
    # have variance and third central moment equal to it, and P(0) = exp(-mean)
    mean = values.mean()
    assert 2.5 <= mean < 3.5
    assert values.var() == pytest.approx(mean, rel=0.12)
    assert np.mean((values - mean) ** 3) == pytest.approx(mean, rel=0.3)
    assert np.mean(values == 0) == pytest.approx(math.exp(-mean), abs=0.015)
    assert np.all(values == np.round(values))


def test_a_scenario_built_in_code_is_written_as_toml_that_reads_back():
    """``mhtrack simulate`` writes the scenario's text beside its output; one built from a dict
    gets every key spelled out, so that the room and the rig read back equal."""
    from mhtrack.simulator.scenario import from_dict
    sc = from_dict(tomllib.loads(tiny(TWO_TARGETS)))
    assert sc.source_text  # from the parsed dict, not from the text
    back = loads_scenario(tiny(TWO_TARGETS))
    again = loads_scenario(from_dict(tomllib.loads(tiny(TWO_TARGETS)), text="").source_text)
    for part in ("scenario", "room", "cameras", "lights", "targets"):
        assert getattr(again, part) == getattr(back, part), part
