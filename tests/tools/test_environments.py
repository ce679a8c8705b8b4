"""Photographed surroundings for the mesh renderer (egomocap/render/environment.py): panoramas
read, looked up, lit by spherical harmonics, and drawn around a real mocap clip's body.

The core tests write small synthetic panoramas of known content; the shared set of 36 real
ones is read by the test marked full_data."""

import dataclasses
import math

import cv2
import numpy as np
import pytest

from ego_msgs_py.fisheye import FisheyeCamera
from ego_msgs_py.transforms import invert_transform
from egomocap.cli.options import environments_option
from egomocap.data.paths import default_environments
from egomocap.render.anny_body import AnnyBody, BodyShape
from egomocap.render.body import FIRST_BODY_PART, PART_BACKGROUND, PART_FLOOR
from egomocap.render.environment import GROUND_LUMINANCE, EnvironmentSet, Panorama, PanoramaSetting, find_environments
from egomocap.render.looks import MeshLook, PhotoTexture, outfit_albedo
from egomocap.render.mesh_renderer import MeshRenderer
from egomocap.synth.dataset import build_dataset

from data_files import CALIBRATIONS, FULL_DATA, REPO_MOCAP, needs_full_data
from panoramas import SUN, directions, synthetic_environments, write_panorama

AVERAGE = {"gender": 0.5, "age": 0.8, "muscle": 0.5, "weight": 0.5, "proportions": 0.5}


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return synthetic_environments(tmp_path_factory.mktemp("environments"))


def test_an_even_light_lights_every_surface_alike_and_is_normalised(folder):
    room = Panorama.load(folder / "room.hdr", width=256)
    assert room.radiance.shape == (128, 256, 3)
    # Radiance r everywhere: the ground's luminance is r and a grey body's 0.5 r, their mean the target.
    level = GROUND_LUMINANCE / 0.75
    assert float(room.radiance.mean()) == pytest.approx(level, rel=1e-3)
    normals = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -0.6, 0.8]])
    np.testing.assert_allclose(room.irradiance(normals), level, rtol=1e-3)  # a white surface sends it all back
    assert room.dominant_light()[1] < 1e-6


def test_the_sun_lights_what_faces_it_and_casts_the_shadow(folder):
    field = Panorama.load(folder / "field.hdr", width=256)
    sun = SUN
    direction, directionality = field.dominant_light()
    assert math.degrees(math.acos(direction @ sun)) < 10 and directionality > 0.5
    facing, away = field.irradiance(np.array([sun, -sun]))
    assert facing.mean() > 5 * away.mean()
    # Turned by a yaw, the light turns with it.
    turned, _ = field.dominant_light(math.pi / 2)
    assert math.degrees(math.acos(turned @ np.array([0.0, sun[0], sun[2]]))) < 10
    setting = PanoramaSetting(field, 0.0, 1.0)
    assert setting.shadow[1] > 0.5


def test_rays_look_up_sky_and_ground_and_turn_with_the_yaw(tmp_path):
    d = directions(64, 128)
    marked = np.where(d[..., 2:] < 0, [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]).astype(np.float32)
    marked[(d @ np.array([1.0, 0.0, 0.0])) > math.cos(math.radians(8))] = [0.0, 1.0, 0.0]
    panorama = Panorama.load(write_panorama(tmp_path / "marked.hdr", marked), width=128)
    down, up, ahead, left = panorama.lookup(np.array([[0, 0, -1.0], [0, 0, 1.0], [1.0, 0, 0], [0, 1.0, 0]]))
    assert down.argmax() == 0 and up.argmax() == 2 and ahead.argmax() == 1 and left.argmax() != 1
    assert panorama.lookup(np.array([[0, 1.0, 0]]), yaw=math.pi / 2)[0].argmax() == 1


def test_bad_panoramas_and_folders_are_one_clear_error(tmp_path, folder):
    cv2.imwrite(str(tmp_path / "square.hdr"), np.ones((32, 32, 3), np.float32))
    with pytest.raises(ValueError, match=r"square.hdr: 32x32 px is not an equirectangular panorama"):
        Panorama.load(tmp_path / "square.hdr")
    (tmp_path / "junk.hdr").write_text("no image")
    with pytest.raises(ValueError, match="junk.hdr: not an image OpenCV can read"):
        Panorama.load(tmp_path / "junk.hdr")
    with pytest.raises(ValueError, match="--environments .*nowhere: no such folder"):
        find_environments(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no .hdr panoramas in it"):
        EnvironmentSet(tmp_path / "empty")
    assert [p.name for p in find_environments(folder)] == ["field.hdr", "room.hdr"]
    assert environments_option("none") is None and environments_option(str(folder)) == folder
    assert environments_option(None) == default_environments()


@pytest.fixture(scope="module")
def walk(tmp_path_factory):
    out = tmp_path_factory.mktemp("walk")
    manifest = build_dataset([REPO_MOCAP / "cmu_bvh_iclone" / "subjects" / "007" / "007_01.bvh"], out,
                             progress=lambda line: None)
    with np.load(out / manifest["clips"][0]["file"]) as data:
        return data["global"][:1], (data["cam_to_world"] @ invert_transform(data["camera_from_head"]))[:1], \
            data["cam_to_world"][:1]


def test_a_body_stands_in_the_panorama_on_its_ground_with_its_shadow(folder, walk):
    joints, world_from_head, cam_to_world = walk
    renderer = MeshRenderer(FisheyeCamera.from_file(CALIBRATIONS["mo2cap2"]))
    body = AnnyBody(BodyShape.of_height(1.7, AVERAGE))
    posed = body.pose(joints, world_from_head)
    environments = EnvironmentSet(folder)
    look = MeshLook.sample(np.random.default_rng(0), body, cam_to_world[:, :3, 3], environments)
    effects = dataclasses.replace(look.effects, exposure=1.0, vignetting=0.0, noise_sigma=0.0, blur_sigma_px=0.0,
                                  jpeg_quality=0, motion_blur_px=0.0)
    field = PanoramaSetting(environments.panorama(0), 0.0, 1.0)
    look = dataclasses.replace(look, environment=field,
                               appearance=dataclasses.replace(look.appearance, effects=effects))
    frame = renderer.render(body, posed.vertices[0], posed.joints[0], posed.world_from_camera[0], look, 0, 256)
    grid = renderer.pixel_grid(256)
    world_rays = grid.rays @ posed.world_from_camera[0, :3, :3].T
    parts = frame.part_ids[grid.inside]
    assert (parts >= FIRST_BODY_PART).mean() > 0.1  # the body is drawn over its surroundings
    surroundings = parts < FIRST_BODY_PART
    # Below the horizon the floor, z-buffered at its distance; above it the background.
    expected = np.where(world_rays[:, 2] < -1e-6, PART_FLOOR, PART_BACKGROUND)
    assert (parts[surroundings] == expected[surroundings]).mean() > 0.97
    # The ground's green where the floor is not in the body's shadow.
    floor = frame.image[grid.inside][parts == PART_FLOOR].astype(float)
    assert np.median(floor[:, 1]) > np.median(floor[:, 0]) + 20
    # The sun at 60 degrees casts the body's shadow: floor pixels darker than the ground's own
    # (a third of its light; after the camera's gamma about two thirds of its pixel values).
    brightness = floor.sum(1)
    assert (brightness < 0.8 * np.median(brightness)).sum() > 50


def test_photographic_clothes_carry_the_panoramas_texture(folder):
    body = AnnyBody(BodyShape.of_height(1.7, AVERAGE))
    environments = EnvironmentSet(folder)
    texture = PhotoTexture.sample(np.random.default_rng(2), environments, np.array([0.5, 0.2, 0.2]))
    assert texture.image.shape == (PhotoTexture.CROP_PX,) * 2 + (3,)
    np.testing.assert_allclose(texture.image.reshape(-1, 3).mean(0), 1.0, rtol=1e-4)
    colours = texture.albedo(body.rest_vertices, None)
    assert colours.shape == (len(body.rest_vertices), 3) and 0.0 <= colours.min() and colours.max() <= 1.0
    for seed in range(20):
        albedo = outfit_albedo(np.random.default_rng(seed), body, environments)
        assert np.isfinite(albedo).all() and 0.0 <= albedo.min() and albedo.max() <= 1.0
    # Without environments the outfits are drawn as before: the same rng gives the same colours.
    assert (outfit_albedo(np.random.default_rng(3), body) == outfit_albedo(np.random.default_rng(3), body)).all()


@needs_full_data
@pytest.mark.slow
def test_the_shared_panoramas_load_and_light_plausibly():
    environments = EnvironmentSet(FULL_DATA / "environments")
    assert len(environments) == 36 and environments.record()["panoramas"] == 36
    for index in range(len(environments)):
        panorama = environments.panorama(index)
        assert panorama.radiance.shape == (512, 1024, 3) and np.isfinite(panorama.radiance).all()
        up = panorama.irradiance(np.array([[0.0, 0.0, 1.0]]))[0]
        assert 0.05 < float(up.mean()) < 20.0, panorama.name  # the body neither black nor blown out
        direction, directionality = panorama.dominant_light()
        assert np.isclose(np.linalg.norm(direction), 1.0) and 0.0 <= directionality <= 1.0


def test_the_commands_render_in_the_panoramas_they_are_given(folder, tmp_path, capsys):
    """render, eval and bag make take --environments; a wrong pairing is one line."""
    import json

    from egomocap.cli import main

    from data_files import WALK

    sequences = tmp_path / "sequences"
    build_dataset([WALK], sequences, progress=lambda line: None)
    out = tmp_path / "renders"
    assert main(["render", "--sequences", str(sequences), "--calibration", str(CALIBRATIONS["mo2cap2"]),
                 "--out", str(out), "--renderer", "mesh", "--environments", str(folder), "--max-frames", "2"]) == 0
    written = sorted(out.rglob("*.png"))
    assert len(written) == 2
    with np.load(next(out.rglob("labels.npz"))) as labels:
        assert labels["joints_2d"].shape == (2, 15, 2) and labels["heatmaps"].shape == (2, 15, 64, 64)
    capsys.readouterr()
    assert main(["render", "--sequences", str(sequences), "--calibration", str(CALIBRATIONS["mo2cap2"]),
                 "--out", str(tmp_path / "capsules"), "--environments", str(folder)]) == 2
    assert "--environments are drawn by the mesh renderer" in capsys.readouterr().err

    report = tmp_path / "report.json"
    assert main(["eval", "--mocap", str(WALK), "--out", str(report), "--estimator", "oracle", "--max-frames", "12",
                 "--methods", "slam", "--jobs", "1", "--environments", str(folder)]) == 0
    recorded = json.loads(report.read_text())["environments"]
    assert recorded["panoramas"] == 2 and recorded["sha256"] == EnvironmentSet(folder).digest
    assert main(["eval", "--mocap", str(WALK), "--out", str(tmp_path / "none.json"), "--estimator", "oracle",
                 "--max-frames", "12", "--methods", "slam_one_euro", "--jobs", "1", "--environments", "none"]) == 0
    assert (tmp_path / "none_error_over_time.png").is_file()  # drawn for whichever methods ran
    assert json.loads((tmp_path / "none.json").read_text())["environments"] is None
    capsys.readouterr()
    assert main(["eval", "--mocap", str(WALK), "--out", str(report), "--estimator", "oracle",
                 "--environments", str(tmp_path / "nowhere")]) == 2
    assert "nowhere: no such folder" in capsys.readouterr().err

    bag = tmp_path / "bag"
    assert main(["bag", "make", "--mocap", str(WALK), "--out", str(bag), "--max-frames", "3",
                 "--environments", str(folder)]) == 0
    assert bag.is_dir()
