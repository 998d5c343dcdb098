import numpy as np
import pytest

from gp2.evaluation import pointcloud, report


@pytest.mark.parametrize("binary", [True, False])
def test_ply_round_trip_and_header(tmp_path, binary):
    rng = np.random.default_rng(0)
    points = rng.normal(size=(50, 3)).astype(np.float32)
    colors = rng.integers(0, 256, size=(50, 3), dtype=np.uint8)
    path = pointcloud.write_ply(tmp_path / "c.ply", points, colors, binary=binary)
    head = path.read_bytes()[:400]
    fmt = b"binary_little_endian" if binary else b"ascii"
    assert head.startswith(b"ply\nformat " + fmt + b" 1.0\nelement vertex 50\nproperty float x\n")
    assert b"property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n" in head
    got_points, got_colors = pointcloud.read_ply(path)
    assert np.array_equal(got_colors, colors)
    np.testing.assert_allclose(got_points, points, rtol=1e-5 if not binary else 0, atol=1e-6)
    if binary:  # 15 bytes per vertex after the header
        assert len(path.read_bytes()) - path.read_bytes().index(b"end_header\n") - 11 == 50 * 15


def test_depth_to_points_unprojects_valid_pixels_only():
    depth = np.full((4, 6), 2.0, np.float32)
    mask = np.ones((4, 6), bool)
    mask[0, 0] = False
    k = np.array([[2.0, 0, 3.0], [0, 2.0, 2.0], [0, 0, 1]])
    points, colors = pointcloud.depth_to_points(depth, k, mask, np.ones((4, 6, 3)))
    assert points.shape == (23, 3) and np.all(colors == 255)
    # pixel (u=5, v=3): x = (5-3)*2/2 = 2, y = (3-2)*2/2 = 1
    assert np.allclose(points[-1], [2.0, 1.0, 2.0])


@pytest.mark.parametrize("projection", ["perspective", "orthographic"])
def test_render_keeps_the_nearest_point(projection):
    # Two points on the optical axis of the virtual camera (yaw = pitch = 0): the nearer is red.
    points = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 3.0], [1.0, 0.0, 2.0]])
    colors = np.array([[255, 0, 0], [0, 0, 255], [0, 255, 0]], np.uint8)
    image = pointcloud.render_points(
        points,
        colors,
        (41, 41),
        yaw_deg=0,
        pitch_deg=0,
        projection=projection,
        center=np.array([0.0, 0.0, 2.0]),
        extent=1.0,
        point_size=1,
    )
    assert tuple(image[20, 20]) == (255, 0, 0)
    assert tuple(image[20, 40]) == (0, 255, 0)  # x = +extent lands on the right border
    assert (image == 255).all(axis=2).sum() == 41 * 41 - 2


def test_colorize_and_side_by_side_shapes():
    depth = np.linspace(1, 5, 30, dtype=np.float32).reshape(5, 6)
    mask = depth < 4.5
    colored = report.colorize_depth(depth, mask)
    assert colored.shape == (5, 6, 3) and colored.dtype == np.uint8
    assert (colored[~mask] == 0).all() and colored[mask].any()
    # Near is brighter than far under the inverse-depth colormap.
    assert colored[0, 0].astype(int).sum() > colored[4, 0].astype(int).sum()
    joined = report.side_by_side([colored, colored, colored], gap=2)
    assert joined.shape == (5, 6 * 3 + 4, 3)
