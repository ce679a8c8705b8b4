import argparse
import json

import cv2
import numpy as np
import pytest

from ego_msgs_py.crop import MO2CAP2_CROP
from ego_msgs_py.fisheye import FisheyeCamera
from ego_msgs_py.skeleton import JOINT_INDEX
from egomocap.cli.render import add_render_command
from egomocap.render import (
    FIRST_BODY_PART,
    MEAN_LOCAL_POSE,
    MEAN_POSE_CAMERA,
    PART_ID,
    FisheyeRenderer,
    benchmark_renderer,
    build_body,
    contact_sheet,
    heatmap_sheet,
    standing_world_from_camera,
)
from egomocap.render.body import LEG_PARTS, Ellipsoid, RoundCone
from egomocap.render.raycast import first_hits, intersect, ray_round_cone
from egomocap.render.sequences import frame_rng, sequence_look
from egomocap.synth.dataset import egocentric_clip
from egomocap.synth.headcam import HeadCamera

from data_files import CALIBRATIONS, SUBJECT_02

HEAD = MEAN_POSE_CAMERA.camera_from_head()
WORLD = standing_world_from_camera(MEAN_LOCAL_POSE)


@pytest.fixture(scope="module")
def mo2cap2():
    return FisheyeRenderer.from_file(CALIBRATIONS["mo2cap2"])


@pytest.fixture(scope="module")
def mean_full(mo2cap2):
    return mo2cap2.render(MEAN_LOCAL_POSE, HEAD, WORLD, rng=0, size="full")


@pytest.fixture(scope="module")
def renderers():
    return {name: FisheyeRenderer.from_file(path) for name, path in CALIBRATIONS.items()}


@pytest.mark.parametrize("calibration", sorted(CALIBRATIONS))
def test_joints_2d_are_exactly_the_camera_projection(renderers, calibration):
    renderer = renderers[calibration]
    pose = MEAN_LOCAL_POSE + np.random.default_rng(1).normal(0, 0.02, MEAN_LOCAL_POSE.shape)
    frame = renderer.render(pose, HEAD, WORLD, rng=3, size=256)
    np.testing.assert_array_equal(frame.joints_2d, renderer.camera.project(pose))
    np.testing.assert_array_equal(frame.distances, np.linalg.norm(pose, axis=1))
    # The image circle sits where this calibration puts it, black outside.
    inside = renderer.camera.inside_circle(MO2CAP2_CROP.grid_centres(256))
    assert not frame.image[~inside].any()
    assert (frame.part_ids[inside] > 0).all() and frame.image[inside].mean() > 5
    assert frame.body_mask.sum() > 0.1 * inside.sum()


def test_visible_joints_lie_on_the_body_and_hidden_ones_behind_a_part(mo2cap2, mean_full):
    frame = mean_full
    visible = frame.visible
    names = [name for name, j in JOINT_INDEX.items() if visible[j]]
    assert {"R_shoulder", "L_shoulder", "R_wrist", "L_wrist", "R_foot", "L_foot"} <= set(names)
    pixels = np.round(frame.joints_2d).astype(int)
    assert (frame.part_ids[pixels[visible, 1], pixels[visible, 0]] >= FIRST_BODY_PART).all()
    # Rays through exactly the joints' pixels: a visible joint's first surface is its own flesh,
    # no nearer than its distance minus the largest limb radius and the tolerance.
    parts, hit = mo2cap2.nearest_surface(MEAN_LOCAL_POSE, HEAD, WORLD, frame.joints_2d, rng=0)
    assert (parts[visible] >= FIRST_BODY_PART).all()
    assert (hit[visible] >= frame.distances[visible] - 0.09 - 0.01).all()
    # Standing upright, the hips are hidden behind the chest and the knees behind their thighs.
    for joint, occluder in (("R_hip", "torso"), ("L_hip", "torso"), ("R_knee", "R_thigh"), ("L_knee", "L_thigh")):
        j = JOINT_INDEX[joint]
        assert not visible[j]
        assert parts[j] == PART_ID[occluder]
        assert hit[j] < frame.distances[j] - 0.15


def test_outside_black_deterministic_per_seed(mo2cap2, mean_full):
    inside = mo2cap2.camera.inside_circle(
        np.stack(np.meshgrid(np.arange(1280.0), np.arange(1024.0)), axis=-1))
    assert mean_full.image.shape == (1024, 1280, 3) and mean_full.image.dtype == np.uint8
    assert not mean_full.image[~inside].any() and (mean_full.part_ids[~inside] == 0).all()
    assert np.isinf(mean_full.hit_distance[~inside]).all()
    first = mo2cap2.render(MEAN_LOCAL_POSE, HEAD, WORLD, rng=7, size=256)
    again = mo2cap2.render(MEAN_LOCAL_POSE, HEAD, WORLD, rng=np.random.default_rng(7), size=256)
    other = mo2cap2.render(MEAN_LOCAL_POSE, HEAD, WORLD, rng=8, size=256)
    assert first.image.shape == (256, 256, 3)
    np.testing.assert_array_equal(first.image, again.image)
    assert np.abs(first.image.astype(int) - other.image).mean() > 10
    # The crop is ray-cast at exactly its pixel centres.
    centres = MO2CAP2_CROP.grid_centres(256)
    inside = mo2cap2.camera.inside_circle(centres)
    parts, _ = mo2cap2.nearest_surface(MEAN_LOCAL_POSE, HEAD, WORLD, centres[inside], rng=7)
    np.testing.assert_array_equal(first.part_ids[inside], parts)


def test_chin_and_neck_fill_the_bottom_edge_and_the_legs_hide_behind_the_torso(mo2cap2, mean_full):
    camera = mo2cap2.camera
    v = np.arange(1024.0)[:, None] + np.zeros((1, 1280))
    grid = mo2cap2.pixel_grid("full")
    bottom = grid.inside & (v >= camera.cy + 0.85 * camera.image_circle_radius)
    head_or_neck = np.isin(mean_full.part_ids, [PART_ID["head"], PART_ID["neck"]])
    assert (head_or_neck & bottom).sum() > 0.6 * bottom.sum()
    # Legs: the pixels they show are a small part of what they would cover with nothing in front.
    legs = [p for p in build_body(MEAN_LOCAL_POSE, HEAD).primitives if p.part in LEG_PARTS]
    unoccluded = (first_hits(np.zeros(3), grid.rays, legs).primitive >= 0).sum()
    shown = np.isin(mean_full.part_ids, LEG_PARTS).sum()
    assert shown < 0.4 * unoccluded
    # What does show (the knees' fronts and the feet) is near the image centre.
    rows, cols = np.nonzero(np.isin(mean_full.part_ids, LEG_PARTS))
    assert np.hypot(cols - camera.cx, rows - camera.cy).max() < 0.25 * camera.image_circle_radius
    assert np.isin(mean_full.part_ids, [PART_ID["R_foot"], PART_ID["L_foot"]]).sum() > 300


def test_heatmaps_peak_at_the_projected_joints(mo2cap2):
    pose = MEAN_LOCAL_POSE.copy()
    pose[JOINT_INDEX["L_wrist"]] = [-0.10, -0.05, -0.20]  # hand raised behind the camera: outside the circle
    frame = mo2cap2.render(pose, HEAD, WORLD, rng=0, size=256)
    assert frame.heatmaps.shape == (15, 64, 64) and frame.heatmaps.dtype == np.float32
    cells = MO2CAP2_CROP.fisheye_to_grid(frame.joints_2d, 64)
    for j in range(15):
        if j == JOINT_INDEX["L_wrist"]:
            assert not frame.heatmaps[j].any() and not frame.visible[j]
            continue
        row, col = np.unravel_index(frame.heatmaps[j].argmax(), (64, 64))
        assert abs(col - cells[j, 0]) <= 0.5 and abs(row - cells[j, 1]) <= 0.5
        assert frame.heatmaps[j].max() > 0.8


def test_joint_visibility_equals_the_rendered_labels(mo2cap2):
    _, local, cam_to_world = egocentric_clip(SUBJECT_02 / "02_05.amc")
    head = HeadCamera().camera_from_head()
    shape, appearance = sequence_look(0, "02_05", cam_to_world)
    hidden_and_seen = np.zeros(2, int)
    for index in range(0, len(local), 40):
        args = (local[index], head, cam_to_world[index])
        frame = mo2cap2.render(*args, frame_rng(0, "02_05", index), 256, appearance=appearance, shape=shape)
        visible, in_circle = mo2cap2.joint_visibility(*args, frame_rng(0, "02_05", index), appearance=appearance,
                                                      shape=shape)
        np.testing.assert_array_equal(visible, frame.visible)
        np.testing.assert_array_equal(in_circle, frame.heatmaps.any(axis=(1, 2)))
        hidden_and_seen += [(~visible).sum(), visible.sum()]
    assert hidden_and_seen.min() > 10
    # Shape and appearance drawn from the generator (seeds whose body shapes change what is seen),
    # in render's order; a joint outside the circle.
    pose = MEAN_LOCAL_POSE.copy()
    pose[JOINT_INDEX["L_wrist"]] = [-0.10, -0.05, -0.20]
    seen = set()
    for seed in (2, 3, 4):
        visible, in_circle = mo2cap2.joint_visibility(pose, HEAD, WORLD, rng=seed)
        np.testing.assert_array_equal(visible, mo2cap2.render(pose, HEAD, WORLD, rng=seed).visible)
        assert in_circle.sum() == 14 and not in_circle[JOINT_INDEX["L_wrist"]]
        seen.add(visible.tobytes())
    assert len(seen) > 1


def test_round_cone_intersection_is_exact_and_culling_drops_no_hit():
    rng = np.random.default_rng(4)
    # Against a dense march through the exact union of spheres swept along the axis.
    a, b, ra, rb = np.array([0.05, 0.1, 0.8]), np.array([0.25, -0.1, 1.1]), 0.09, 0.03
    targets = a + rng.uniform(-0.3, 1.3, (60, 1)) * (b - a) + rng.normal(0, 0.08, (60, 3))
    rays = targets / np.linalg.norm(targets, axis=1, keepdims=True)
    t = ray_round_cone(np.zeros(3), rays, a, b, ra, rb)
    steps = np.linspace(0.5, 1.5, 2001)
    s = np.linspace(0.0, 1.0, 201)
    centres, radii = a + s[:, None] * (b - a), ra + s * (rb - ra)
    for ray, got in zip(rays, t):
        points = steps[:, None] * ray
        inside = (np.linalg.norm(points[:, None] - centres[None], axis=2) < radii).any(axis=1)
        expected = steps[np.argmax(inside)] if inside.any() else np.inf
        assert got == pytest.approx(expected, abs=1e-3) if np.isfinite(expected) else np.isinf(got)
    assert np.isfinite(t).sum() > 20
    # Culled first hits equal the plain minimum over every primitive, from the camera and for
    # parallel (shadow) rays.
    body = build_body(MEAN_LOCAL_POSE, HEAD)
    directions = rng.normal(size=(3000, 3)) + [0, 0.5, 2.0]
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    hits = first_hits(np.zeros(3), directions, body.primitives)
    plain = np.min([intersect(p, np.zeros(3), directions) for p in body.primitives], axis=0)
    np.testing.assert_array_equal(hits.distance, plain)
    origins = rng.uniform([-0.6, -0.6, 0.0], [0.6, 0.6, 1.8], (3000, 3))
    light = np.array([0.2, -0.3, -0.93]) / np.linalg.norm([0.2, -0.3, -0.93])
    hits = first_hits(origins, light, body.primitives)
    plain = np.min([intersect(p, origins, light) for p in body.primitives], axis=0)
    np.testing.assert_array_equal(hits.distance, plain)
    assert np.isfinite(plain).sum() > 100


def test_bad_inputs_raise_clear_errors(mo2cap2, tmp_path):
    with pytest.raises(ValueError, match=r"local_joints must have shape \(15, 3\), got \(14, 3\)"):
        mo2cap2.render(MEAN_LOCAL_POSE[:14], HEAD, WORLD)
    broken = MEAN_LOCAL_POSE.copy()
    broken[JOINT_INDEX["R_knee"], 2] = np.nan
    with pytest.raises(ValueError, match=r"local_joints must be finite; R_knee is not"):
        mo2cap2.render(broken, HEAD, WORLD)
    with pytest.raises(ValueError, match=r"world_from_camera must be a rigid transform"):
        mo2cap2.render(MEAN_LOCAL_POSE, HEAD, WORLD * 2.0)
    with pytest.raises(ValueError, match=r"camera_from_head must be a 4x4 matrix"):
        mo2cap2.render(MEAN_LOCAL_POSE, HEAD[:3], WORLD)
    with pytest.raises(ValueError, match=r"camera inside the wearer's head"):
        mo2cap2.render(MEAN_LOCAL_POSE, HeadCamera(forward_m=0.05, up_m=0.08, pitch_deg=98.0).camera_from_head(), WORLD)
    hand_on_lens = MEAN_LOCAL_POSE.copy()
    hand_on_lens[JOINT_INDEX["R_wrist"]] = [0.0, 0.0, 0.02]
    with pytest.warns(UserWarning, match=r"camera lies inside the wearer's R_forearm, R_hand; not drawn"):
        mo2cap2.render(hand_on_lens, HEAD, WORLD)
    with pytest.raises(ValueError, match=r"size must be 'full' or a crop side"):
        mo2cap2.render(MEAN_LOCAL_POSE, HEAD, WORLD, size=300)
    below = WORLD.copy()
    below[2, 3] = -0.5
    with pytest.raises(ValueError, match=r"outside the room .* \(floor at z = 0\)"):
        mo2cap2.render(MEAN_LOCAL_POSE, HEAD, below)
    calibration = json.loads(CALIBRATIONS["mo2cap2"].read_text())
    calibration["size"] = [1920, 1080]
    with pytest.raises(ValueError, match=r"is 1920x1080 px; the crop and heatmaps need a 1280x1024 image"):
        FisheyeRenderer(FisheyeCamera.from_dict(calibration))


def _cli(argv):
    parser = argparse.ArgumentParser(prog="egomocap")
    add_render_command(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["render", *map(str, argv)])
    args.run(args)


def _write_sequence(path, frames=5, **overrides):
    local = np.repeat(MEAN_LOCAL_POSE[None], frames, axis=0)
    local[:, JOINT_INDEX["R_wrist"], 1] -= np.linspace(0.0, 0.2, frames)  # raise the right hand
    cam_to_world = np.repeat(WORLD[None], frames, axis=0)
    cam_to_world[:, 0, 3] += np.linspace(0.0, 0.4, frames)
    arrays = {"local": local, "global": local, "cam_to_world": cam_to_world, "camera_from_head": HEAD, "fps": 25.0}
    arrays.update(overrides)
    np.savez(path, **{k: v for k, v in arrays.items() if v is not None})
    return arrays


def test_render_command_writes_images_and_labels(tmp_path, mo2cap2):
    arrays = _write_sequence(tmp_path / "walk.npz")
    _cli(["--sequences", tmp_path, "--calibration", CALIBRATIONS["mo2cap2"], "--out", tmp_path / "out",
          "--every", 2, "--seed", 5, "--max-frames", 2])
    folder = tmp_path / "out" / "walk"
    labels = np.load(folder / "labels.npz")
    np.testing.assert_array_equal(labels["frames"], [0, 2])
    assert labels["heatmaps"].shape == (2, 15, 64, 64) and labels["heatmaps"].dtype == np.float16
    assert labels["joints_2d"].shape == (2, 15, 2) and labels["visible"].shape == (2, 15)
    np.testing.assert_array_equal(labels["joints_2d"][1], mo2cap2.camera.project(arrays["local"][2]))
    assert sorted(p.name for p in folder.glob("*.png")) == ["000000.png", "000002.png"] == list(labels["files"])
    # The PNG holds the rendered RGB image (BGR on disk, as OpenCV writes it).
    shape, appearance = sequence_look(5, "walk", arrays["cam_to_world"])
    expected = mo2cap2.render(arrays["local"][2], HEAD, arrays["cam_to_world"][2], frame_rng(5, "walk", 2), 256,
                              appearance=appearance, shape=shape)
    np.testing.assert_array_equal(cv2.imread(str(folder / "000002.png"))[..., ::-1], expected.image)


@pytest.mark.parametrize("override, message", [
    ({"fps": None}, r"walk.npz: key 'fps' is missing"),
    ({"local": np.zeros((5, 14, 3))}, r"walk.npz: key 'local' has shape \(5, 14, 3\), expected \(T, 15, 3\)"),
    ({"cam_to_world": np.zeros((4, 4, 4))}, r"walk.npz: key 'cam_to_world' has shape \(4, 4, 4\)"),
    ({"camera_from_head": np.eye(4) * 2}, r"walk.npz: key 'camera_from_head' is not a rigid transform"),
])
def test_render_command_rejects_bad_sequences(tmp_path, override, message):
    _write_sequence(tmp_path / "walk.npz", **override)
    with pytest.raises(ValueError, match=message):
        _cli(["--sequences", tmp_path / "walk.npz", "--calibration", CALIBRATIONS["mo2cap2"], "--out", tmp_path / "o"])


def test_render_command_rejects_missing_files_and_bad_calibrations(tmp_path):
    _write_sequence(tmp_path / "walk.npz")
    with pytest.raises(ValueError, match=r"nothing.npz: no such file or folder"):
        _cli(["--sequences", tmp_path / "nothing.npz", "--calibration", CALIBRATIONS["mo2cap2"], "--out", tmp_path])
    (tmp_path / "bad.json").write_text('{"intrinsic": [[500, 0, 640, 0], [0, 500, 512, 0]]}')
    with pytest.raises(ValueError, match=r"bad.json \(OCamCalib JSON\): field 'size' is missing"):
        _cli(["--sequences", tmp_path / "walk.npz", "--calibration", tmp_path / "bad.json", "--out", tmp_path])
    (tmp_path / "junk.npz").write_text("not a zip")
    with pytest.raises(ValueError, match=r"junk.npz: not a readable npz file"):
        _cli(["--sequences", tmp_path / "junk.npz", "--calibration", CALIBRATIONS["mo2cap2"], "--out", tmp_path])


def test_pictures_and_benchmark(mo2cap2, mean_full, tmp_path):
    crop = mo2cap2.render(MEAN_LOCAL_POSE, HEAD, WORLD, rng=0, size=256)
    sheet = contact_sheet([mean_full, crop], tmp_path / "sheet.png", tile_height=256)
    assert sheet.shape == (256, 320 + 256, 3) and (tmp_path / "sheet.png").stat().st_size > 1000
    assert heatmap_sheet(crop, tmp_path / "heat.png").shape[1] == 512 + 5 * 160
    result = benchmark_renderer(mo2cap2.camera, sizes=(256,), repeats=2)
    assert result["sizes"]["256"]["frames_per_second"] > 0


def test_body_primitives_cover_their_joints():
    body = build_body(MEAN_LOCAL_POSE, HEAD)
    assert all(isinstance(p, (RoundCone, Ellipsoid)) for p in body.primitives)
    for j, joint in enumerate(MEAN_LOCAL_POSE):
        assert any(p.contains(joint) for p in body.primitives), j
    assert not any(p.contains(np.zeros(3)) for p in body.primitives)
