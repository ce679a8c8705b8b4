import numpy as np
import pytest

from ego_msgs_py.crop import MO2CAP2_CROP, CropGeometry


def test_heatmap_cell_centres_follow_the_mo2cap2_convention():
    centres = MO2CAP2_CROP.grid_centres(64)
    assert centres.shape == (64, 64, 2)
    i, j = 10, 37
    np.testing.assert_allclose(centres[i, j], [128 + 16 * j + 7.5, 16 * i + 7.5])
    np.testing.assert_allclose(MO2CAP2_CROP.grid_centres(256)[0, 0], [128 + 1.5, 1.5])


def test_grid_round_trip_and_extent():
    uv = np.random.default_rng(0).uniform([128, 0], [1152, 1024], (100, 2))
    for size in (64, 256):
        xy = MO2CAP2_CROP.fisheye_to_grid(uv, size)
        np.testing.assert_allclose(MO2CAP2_CROP.grid_to_fisheye(xy, size), uv)
        # The crop's outer pixel edges map to the grid's outer cell edges.
        np.testing.assert_allclose(MO2CAP2_CROP.fisheye_to_grid([[127.5, -0.5], [1151.5, 1023.5]], size),
                                   [[-0.5, -0.5], [size - 0.5, size - 0.5]])


def test_gaussian_heatmaps_peak_at_the_sub_cell_position():
    uv = np.array([[128 + 16 * 20 + 7.5, 16 * 30 + 7.5], [600.0, 700.0]])
    maps = MO2CAP2_CROP.gaussian_heatmaps(uv, sigma_cells=1.5, valid=[True, False])
    assert maps.shape == (2, 64, 64) and maps.dtype == np.float32
    assert maps[0].max() == pytest.approx(1.0) and np.unravel_index(maps[0].argmax(), (64, 64)) == (30, 20)
    assert not maps[1].any()
    # The intensity-weighted centre recovers the fisheye position to a small fraction of a cell.
    off_centre = MO2CAP2_CROP.gaussian_heatmaps(np.array([[640.3, 512.9]]), sigma_cells=1.5)[0]
    rows, cols = np.mgrid[0:64, 0:64]
    xy = [(off_centre * cols).sum() / off_centre.sum(), (off_centre * rows).sum() / off_centre.sum()]
    np.testing.assert_allclose(MO2CAP2_CROP.grid_to_fisheye(xy, 64), [640.3, 512.9], atol=0.01)


@pytest.mark.parametrize("sigma", [1.5, 3.0])
def test_heatmap_peaks_invert_gaussian_heatmaps(sigma):
    rng = np.random.default_rng(0)
    # Anywhere in the grid: its corners, edges and cell centres included.
    xy = np.concatenate([[[0, 0], [63, 63], [0, 63], [63, 0], [0.3, 40.0], [62.7, 10.2], [31, 20]],
                         rng.uniform(0, 63, (1995, 2))])
    amplitude = rng.uniform(0.2, 1.0, len(xy))
    maps = MO2CAP2_CROP.gaussian_heatmaps(MO2CAP2_CROP.grid_to_fisheye(xy, 64), sigma) * amplitude[:, None, None]
    uv, value = MO2CAP2_CROP.heatmap_peaks(maps.reshape(7, -1, 64, 64))
    assert uv.shape == (7, len(xy) // 7, 2) and value.shape == (7, len(xy) // 7)
    assert np.abs(MO2CAP2_CROP.fisheye_to_grid(uv, 64).reshape(-1, 2) - xy).max() < 0.05
    np.testing.assert_allclose(value.ravel(), amplitude, rtol=1e-3)


def test_heatmap_peaks_of_empty_and_odd_maps():
    maps = np.zeros((2, 64, 64), np.float32)
    maps[1, 5, 7] = 2.0  # a single hot cell: its centre, no sub-cell shift
    uv, value = MO2CAP2_CROP.heatmap_peaks(maps)
    assert np.isnan(uv[0]).all() and value[0] == 0.0
    np.testing.assert_allclose(uv[1], MO2CAP2_CROP.grid_centres(64)[5, 7])
    assert value[1] == pytest.approx(2.0)
    # A Gaussian centred beyond the grid peaks at most at the grid's outer cell edge.
    beyond = MO2CAP2_CROP.gaussian_heatmaps(MO2CAP2_CROP.grid_to_fisheye([[-3.0, 30.0]], 64), 1.5)
    np.testing.assert_allclose(MO2CAP2_CROP.fisheye_to_grid(MO2CAP2_CROP.heatmap_peaks(beyond)[0], 64),
                               [[-0.5, 30.0]], atol=1e-6)
    with pytest.raises(ValueError, match=r"maps must have shape \(\.\.\., J, 64, 64\), got \(15, 32, 32\)"):
        MO2CAP2_CROP.heatmap_peaks(np.zeros((15, 32, 32)))


def test_crop_image_and_bad_geometry():
    image = np.zeros((1024, 1280, 3), np.uint8)
    image[:, 128] = 255
    crop = MO2CAP2_CROP.crop_image(image)
    assert crop.shape == (1024, 1024, 3) and crop[:, 0].all() and not crop[:, 1].any()
    with pytest.raises(ValueError, match=r"image of 1024x1024 px does not match the crop geometry's 1280x1024"):
        MO2CAP2_CROP.crop_image(np.zeros((1024, 1024)))
    with pytest.raises(ValueError, match=r"crop of 1000 px is not a multiple of 256"):
        CropGeometry(crop_size=1000)
    with pytest.raises(ValueError, match=r"does not fit"):
        CropGeometry(image_height=900)
