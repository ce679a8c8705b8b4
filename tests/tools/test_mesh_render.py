"""The anny-mesh fisheye renderer (estimator v2's training data): posing from the mocap, the
camera on the head, the z-buffer, visibility, shadows and outfits, on real mocap clips."""

import json

import numpy as np
import pytest

from ego_msgs_py.fisheye import FisheyeCamera
from ego_msgs_py.skeleton import JOINT_INDEX, NUM_JOINTS
from ego_msgs_py.transforms import invert_transform
from egomocap.render.anny_body import HEIGHT_RANGE_M, AnnyBody, BodyShape
from egomocap.render.body import FIRST_BODY_PART, PART_FLOOR, PART_ID
from egomocap.render.environment import EnvironmentSet
from egomocap.render.looks import MeshLook, outfit_albedo
from egomocap.render.mesh_renderer import MeshRenderer, benchmark_mesh_renderer
from egomocap.render.raster import cover, rasterise, ray_boxes
from egomocap.synth.dataset import build_dataset

from data_files import CALIBRATIONS, REPO_MOCAP
from panoramas import synthetic_environments

WALKS = [REPO_MOCAP / "cmu_bvh_iclone" / "subjects" / "007" / "007_01.bvh",
         REPO_MOCAP / "cmu_amp_npy" / "amp_humanoid_walk.npy"]
AVERAGE = {"gender": 0.5, "age": 0.8, "muscle": 0.5, "weight": 0.5, "proportions": 0.5}
LIMBS = [("R_shoulder", "R_elbow"), ("R_elbow", "R_wrist"), ("L_shoulder", "L_elbow"), ("L_elbow", "L_wrist"),
         ("R_hip", "R_knee"), ("R_knee", "R_ankle"), ("L_hip", "L_knee"), ("L_knee", "L_ankle")]


@pytest.fixture(scope="module")
def walks(tmp_path_factory):
    """Two real walks as `egomocap dataset` writes them: (global joints, world_from_head, cam_to_world)."""
    out = tmp_path_factory.mktemp("walks")
    manifest = build_dataset(WALKS, out, progress=lambda line: None)
    clips = []
    for clip in manifest["clips"]:
        with np.load(out / clip["file"]) as data:
            world_from_head = data["cam_to_world"] @ invert_transform(data["camera_from_head"])
            clips.append((data["global"], world_from_head, data["cam_to_world"]))
    return clips


@pytest.fixture(scope="module")
def renderer():
    return MeshRenderer(FisheyeCamera.from_file(CALIBRATIONS["mo2cap2"]))


def camera_frame(posed, points):
    inverse = invert_transform(posed.world_from_camera)
    return np.einsum("tij,tkj->tki", inverse[:, :3, :3], points) + inverse[:, None, :3, 3]


def test_body_shapes_reach_the_asked_heights():
    for height in HEIGHT_RANGE_M:
        assert BodyShape.of_height(height, AVERAGE).height_m == pytest.approx(height, abs=0.002)
    rng = np.random.default_rng(0)
    heights = [BodyShape.sample(rng).height_m for _ in range(12)]
    assert HEIGHT_RANGE_M[0] - 0.002 <= min(heights) and max(heights) <= HEIGHT_RANGE_M[1] + 0.002


def test_posed_limbs_point_where_the_mocap_points_and_stay_rigid(walks):
    joints, world_from_head, _ = walks[0]
    posed = AnnyBody(BodyShape.of_height(1.8, AVERAGE)).pose(joints, world_from_head)
    for a, b in LIMBS:
        ours = posed.joints[:, JOINT_INDEX[b]] - posed.joints[:, JOINT_INDEX[a]]
        theirs = joints[:, JOINT_INDEX[b]] - joints[:, JOINT_INDEX[a]]
        cosine = np.sum(ours * theirs, 1) / np.linalg.norm(ours, axis=1) / np.linalg.norm(theirs, axis=1)
        assert np.degrees(np.arccos(np.clip(cosine, -1, 1))).max() < 0.5, (a, b)
        assert np.linalg.norm(ours, axis=1).std() < 1e-3, (a, b)  # anny's own bone, rigid
    # Standing on the floor where the mocap stands: the lowest foot joint at the mocap's height.
    feet = [JOINT_INDEX[n] for n in ("L_ankle", "R_ankle", "L_foot", "R_foot")]
    np.testing.assert_allclose(posed.joints[:, feet, 2].min(1), joints[:, feet, 2].min(1), atol=1e-5)
    assert (posed.joints[:, JOINT_INDEX["Neck"], 2] > posed.joints[:, JOINT_INDEX["R_hip"], 2] + 0.3).all()


def test_posing_does_not_depend_on_the_processs_thread_count():
    """A clip must render the same pixels in `bag make` (the caller's threads) as in the eval and
    the training workers (one thread): posing always runs on one, and gives the threads back.
    (Without that, 100 frames of the demo clip posed with 2 threads moved up to 6e-7 m.)"""
    import torch

    from egomocap.eval.inputs import egocentric_trajectory

    from data_files import DEMO_CLIP

    before = torch.get_num_threads()
    vertices = {}
    try:
        for threads in (1, 2):
            torch.set_num_threads(threads)
            vertices[threads] = egocentric_trajectory(DEMO_CLIP, max_frames=100).mesh.posed_body.vertices
            assert torch.get_num_threads() == threads
    finally:
        torch.set_num_threads(before)
    assert np.array_equal(vertices[1], vertices[2])


@pytest.mark.parametrize("height", HEIGHT_RANGE_M)
def test_the_camera_sits_on_the_head_as_the_real_rig_does(walks, height):
    """The real rig's lens is about 0.29 m from the neck, 53 degrees off its axis (docs/cameras.md)
    toward the image bottom; a cap's brim keeps it clear of the face."""
    for joints, world_from_head, _ in walks:
        body = AnnyBody(BodyShape.of_height(height, AVERAGE))
        posed = body.pose(joints, world_from_head)
        neck = camera_frame(posed, posed.joints)[:, JOINT_INDEX["Neck"]]
        distance = np.linalg.norm(neck, axis=1)
        assert 0.26 < np.median(distance) < 0.35
        assert 48 < np.median(np.degrees(np.arccos(neck[:, 2] / distance))) < 62
        assert (neck[:, 1] > 0).all()  # toward the image bottom
        assert np.linalg.norm(camera_frame(posed, posed.vertices), axis=2).min() > 0.07


def test_raster_keeps_the_nearest_triangle_and_covers_pixel_centres():
    xy = np.array([[0.0, 0.0], [8.0, 0.0], [0.0, 8.0], [0.0, 0.0], [8.0, 0.0], [0.0, 8.0]])
    depth = np.array([2.0, 2.0, 2.0, 1.0, 1.0, 1.0])
    faces = np.array([[0, 1, 2], [3, 4, 5]], np.int32)
    colours = np.repeat(np.array([[1.0], [2.0]], np.float32), 3, axis=0)
    zbuffer = np.full((10, 10), np.inf, np.float32)
    out, label = np.zeros((10, 10, 1), np.float32), np.zeros((10, 10), np.uint8)
    written = rasterise(xy, depth, faces, np.ones(2, bool), colours, np.array([5, 7], np.uint8), zbuffer, out, label)
    covered = zbuffer < np.inf
    # Pixel centres inside or on the triangle x + y <= 8, x, y >= 0: 45 of them.
    assert covered.sum() == 45 and written == 90
    assert (label[covered] == 7).all() and (out[covered] == 2.0).all() and (zbuffer[covered] == 1.0).all()
    mask = np.zeros((10, 10), bool)
    assert cover(xy, faces[:1], np.ones(1, bool), mask) == 45 and (mask == covered).all()
    # Drawn over a nearer background, nothing shows.
    zbuffer[:] = 0.5
    assert rasterise(xy, depth, faces, np.ones(2, bool), colours, np.zeros(2, np.uint8), zbuffer, out, label) == 0


def test_ray_boxes_finds_the_entry_face():
    rays = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    distance = np.full(3, 10.0)
    box, axis = np.full(3, -1), np.zeros(3, np.int64)
    ray_boxes(np.zeros(3), rays, np.array([[2.0, -1.0, -1.0]]), np.array([[3.0, 1.0, 1.0]]), distance, box, axis)
    assert distance.tolist() == [2.0, 10.0, 10.0] and box.tolist() == [0, -1, -1] and axis[0] == 0


def test_frames_show_the_body_with_labels_from_the_mesh(walks, renderer):
    joints, world_from_head, cam_to_world = walks[0]
    rng = np.random.default_rng(5)
    body = AnnyBody(BodyShape.of_height(1.7, AVERAGE))
    look = MeshLook.sample(rng, body, cam_to_world[:, :3, 3])
    posed = body.pose(joints, world_from_head)
    local = camera_frame(posed, posed.joints)
    inside = renderer.pixel_grid(256).inside
    visible_counts = []
    for t in range(0, len(joints), 15):
        frame = renderer.render(body, posed.vertices[t], posed.joints[t], posed.world_from_camera[t], look, 7, 256)
        np.testing.assert_allclose(frame.local_joints, local[t], atol=1e-9)
        np.testing.assert_allclose(frame.joints_2d, renderer.camera.project(local[t]), atol=1e-9)
        assert frame.image.shape == (256, 256, 3) and not frame.image[~inside].any()
        assert 0.1 < frame.body_mask.sum() / inside.sum() < 0.7
        # The chin and neck at the image bottom, the torso above them.
        rows = np.nonzero(frame.part_ids == PART_ID["head"])[0]
        assert rows.mean() > 170, rows.mean()
        assert frame.visible.any()
        # Each visible joint's pixel shows the body, a hidden one's something nearer than it.
        xy = np.rint(renderer.crop.fisheye_to_grid(frame.joints_2d, 256)).astype(int)
        parts = frame.part_ids[xy[:, 1], xy[:, 0]]
        assert (parts[frame.visible] >= FIRST_BODY_PART).all()
        hidden = ~frame.visible & renderer.camera.inside_circle(frame.joints_2d)
        assert (frame.hit_distance[xy[hidden, 1], xy[hidden, 0]] < frame.distances[hidden]).all()
        visible_counts.append(frame.visible.sum())
        same = renderer.render(body, posed.vertices[t], posed.joints[t], posed.world_from_camera[t], look, 7, 256)
        assert (same.image == frame.image).all()
    # A head-mounted camera sees the arms and feet; the chin, the belly and the thighs seen
    # lengthwise hide the neck, hips and knees.
    assert max(visible_counts) < NUM_JOINTS


def test_visibility_alone_gives_the_labels_a_render_gives(walks, renderer, tmp_path):
    """The z-buffer without the image, in rooms with furniture and in panoramas: the same labels."""
    joints, world_from_head, cam_to_world = walks[1]
    body = AnnyBody(BodyShape.of_height(1.8, AVERAGE))
    posed = body.pose(joints, world_from_head)
    environments = EnvironmentSet(synthetic_environments(tmp_path / "panoramas"))
    hidden = 0
    for seed in range(6):
        look = MeshLook.sample(np.random.default_rng(seed), body, cam_to_world[:, :3, 3],
                               environments if seed % 2 else None)
        for t in range(seed, len(joints), 23):
            frame = renderer.render(body, posed.vertices[t], posed.joints[t], posed.world_from_camera[t], look, 0, 256)
            joints_2d, visible, in_circle = renderer.visibility(body, posed.vertices[t], posed.joints[t],
                                                                posed.world_from_camera[t], look)
            np.testing.assert_array_equal(joints_2d, frame.joints_2d)
            np.testing.assert_array_equal(visible, frame.visible)
            hidden += int((in_circle & ~visible).sum())
    assert hidden > 10


def test_the_body_casts_its_shadow_on_the_floor(walks, renderer):
    joints, world_from_head, cam_to_world = walks[0]
    body = AnnyBody(BodyShape.of_height(1.7, AVERAGE))
    posed = body.pose(joints[:1], world_from_head[:1])
    for seed in range(40):  # a look with shadows and a high light
        look = MeshLook.sample(np.random.default_rng(seed), body, cam_to_world[:1, :3, 3])
        if look.lighting.shadows and look.lighting.direction[2] > 0.8 and not len(look.furniture.low):
            break
    import dataclasses
    effects = dataclasses.replace(look.effects, noise_sigma=0.0, blur_sigma_px=0.0, jpeg_quality=0, motion_blur_px=0.0)
    lit = dataclasses.replace(look, appearance=dataclasses.replace(look.appearance, effects=effects))
    dark = dataclasses.replace(lit, appearance=dataclasses.replace(lit.appearance, lighting=dataclasses.replace(
        lit.lighting, shadows=False)))
    with_shadow = renderer.render(body, posed.vertices[0], posed.joints[0], posed.world_from_camera[0], lit, 0)
    without = renderer.render(body, posed.vertices[0], posed.joints[0], posed.world_from_camera[0], dark, 0)
    floor = with_shadow.part_ids == PART_FLOOR
    darker = floor & (with_shadow.image.astype(int).sum(2) < without.image.astype(int).sum(2) - 6)
    assert darker.sum() > 100
    assert (with_shadow.image[~floor] == without.image[~floor]).all()


def test_outfits_vary_and_cover_the_body():
    body = AnnyBody(BodyShape.of_height(1.7, AVERAGE))
    forearm = np.isin(body.bone_names[body.vertex_bone], ("LeftForeArm", "RightForeArm")) & (body.along_bone < 0.5)
    hand = np.isin(body.bone_names[body.vertex_bone], ("LeftHand", "RightHand"))
    same_as_hands, colours = [], []
    for seed in range(30):
        albedo = outfit_albedo(np.random.default_rng(seed), body)
        assert albedo.shape == (len(body.rest_vertices), 3) and np.isfinite(albedo).all()
        same_as_hands.append(np.abs(albedo[forearm].mean(0) - albedo[hand].mean(0)).max() < 0.02)
        colours.append(albedo.mean(0))
    assert 3 <= sum(same_as_hands) <= 27  # bare forearms (short sleeves or none) and long sleeves both occur
    assert np.std(colours, axis=0).min() > 0.02


def test_renderer_benchmark_reports_frames_per_second(walks, tmp_path):
    joints, world_from_head, cam_to_world = walks[0]
    clip = tmp_path / "clip.npz"
    np.savez(clip, **{"global": joints, "cam_to_world": cam_to_world,
                      "camera_from_head": invert_transform(cam_to_world[0]) @ world_from_head[0]})
    result = benchmark_mesh_renderer(CALIBRATIONS["mo2cap2"], clip, frames=4, repeats=1)
    assert result["frames"] == 4 and result["frames_per_second"] > 0
    json.dumps(result)
