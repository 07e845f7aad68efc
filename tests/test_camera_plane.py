import numpy as np
import pytest
import shapely

from surgvision.errors import InputError
from surgvision.geometry.camera import MAX_RANGE_MM, PinholeCamera, check_cloud, lookup_points, valid_depth
from surgvision.geometry.plane import Plane, fit_plane_ransac
from surgvision.geometry.poses import matrix_from_xyzabc
from surgvision.mapping.locmap import lift_pixels, mask_rectangle, rectangles_view_map

CAM = PinholeCamera(614.0, 614.0, 317.0, 249.0, 640, 480)


def test_project_and_rays_are_inverse(rng):
    px = rng.uniform(0, 640, (20, 2))
    pts = CAM.rays(px) * rng.uniform(300, 900, (20, 1))
    np.testing.assert_allclose(CAM.project(pts), px, atol=1e-9)


def test_lookup_takes_nearest_valid_neighbour():
    cloud = np.zeros((480, 640, 3), np.float32)
    cloud[..., 2] = 500.0
    cloud[95:106, 95:106] = np.nan
    cloud[100, 102] = [1, 2, 600]   # 2 px away: the nearest valid point
    cloud[103, 103] = [9, 9, 900]   # 4.2 px away
    cloud[200:220, 200:220] = np.inf
    valid = valid_depth(cloud)
    pts, how = lookup_points(cloud, valid, [[100, 100], [210, 210], [5, 5], [700, 5]], radius=4)
    assert how.tolist() == ["neighbour", "none", "cloud", "none"]
    np.testing.assert_allclose(pts[0], [1, 2, 600])
    assert np.isnan(pts[1]).all() and np.isnan(pts[3]).all()


def test_valid_depth_is_its_definition_point_by_point(rng):
    c = rng.normal(0, 2 * MAX_RANGE_MM, (24, 32, 3)).astype(np.float32)
    for value, share in ((np.nan, 0.1), (np.inf, 0.05), (-np.inf, 0.05), (0.0, 0.05), (MAX_RANGE_MM, 0.05)):
        c[rng.random(c.shape) < share] = value
    expected = [[all(np.isfinite(v) and abs(v) <= MAX_RANGE_MM for v in p) and p[2] > 0 for p in row] for row in c]
    assert valid_depth(c).tolist() == expected
    assert valid_depth(c.astype(np.float64)).tolist() == expected


def test_lift_falls_back_to_the_table_plane():
    # camera 600 mm above a table at z = 0, looking straight down
    ee2base = matrix_from_xyzabc([500, 0, 600, -np.pi, 0, np.pi])
    plane = Plane.horizontal(0.0)
    px = np.array([[317.0, 249.0], [317.0 + 61.4, 249.0]])
    p, how = lift_pixels(px, CAM, ee2base, np.eye(4), plane, cloud=None)
    assert how.tolist() == ["plane", "plane"]
    np.testing.assert_allclose(p[0], [500, 0, 0], atol=1e-9)
    # 61.4 px at 600 mm = 60 mm along camera x, which is base -x for R = diag(-1, 1, -1)
    np.testing.assert_allclose(p[1], [440, 0, 0], atol=1e-9)


def test_lift_uses_cloud_and_eq1():
    ee2base = matrix_from_xyzabc([500, 0, 600, -np.pi, 0, np.pi])
    cam2ee = matrix_from_xyzabc([10, 20, 30, 0, 0, 0])
    cloud = np.full((480, 640, 3), np.nan, np.float32)
    cloud[249, 317] = [1.0, 2.0, 570.0]
    p, how = lift_pixels([[317, 249]], CAM, ee2base, cam2ee, Plane.horizontal(0.0), cloud=cloud)
    assert how.tolist() == ["cloud"]
    expected = ee2base @ cam2ee @ np.array([1.0, 2.0, 570.0, 1.0])  # Eq. 1: p0 = 0T_EE X^-1 p_C
    np.testing.assert_allclose(p[0], expected[:3], atol=1e-4)


def test_view_polygons_are_the_convex_hulls_of_the_lifted_corners(rng):
    # shapely's hull of each quadrilateral's lifted corners is the reference: convex ones, ones
    # with a corner pushed inside, self-intersecting ones and flat ones (rejected) in one view
    ee2base = matrix_from_xyzabc([500, 0, 600, -np.pi + 0.3, 0.2, np.pi])
    plane = Plane.horizontal(0.0)
    quads = []
    for kind in ["convex", "dent", "bowtie", "flat"] * 6:
        c, a = rng.uniform([150, 120], [490, 360]), rng.uniform(0, np.pi)
        u, v = np.array([np.cos(a), np.sin(a)]), np.array([-np.sin(a), np.cos(a)])
        q = c + np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) @ np.array([60 * u, 15 * v])
        if kind == "dent":
            q[2] = c + 0.2 * (q[2] - c)
        elif kind == "bowtie":
            q[[1, 2]] = q[[2, 1]]
        elif kind == "flat":
            q = c + np.outer(rng.uniform(-50, 50, 4), u)
        quads.append(q)
    vm = rectangles_view_map(7, quads, np.arange(len(quads)) % 3, np.ones(len(quads)), CAM, ee2base, np.eye(4), plane)
    assert [r["det_index"] for r in vm.rejected] == list(range(3, len(quads), 4))
    assert {r["reason"] for r in vm.rejected} == {"degenerate polygon on the table plane"}
    assert vm.det_index.tolist() == [i for i in range(len(quads)) if i % 4 != 3]
    assert vm.class_ids.tolist() == [i % 3 for i in vm.det_index]
    for i, poly in zip(vm.det_index, vm.corners):
        lifted, _ = lift_pixels(quads[i], CAM, ee2base, np.eye(4), plane)
        hull = shapely.MultiPoint(plane.to_2d(lifted)).convex_hull
        got = shapely.Polygon(poly)
        assert shapely.Polygon(poly).exterior.is_ccw
        assert got.symmetric_difference(hull).area < 1e-9 * hull.area


def test_view_map_refuses_class_ids_or_scores_of_another_length():
    ee2base = matrix_from_xyzabc([500, 0, 600, -np.pi, 0, np.pi])
    quads = [np.array([[100, 100], [200, 100], [200, 150], [100, 150]], float)] * 3
    for cls, sc in (([0, 1], [1, 1, 1]), ([0, 1, 2], [1, 1, 1, 1])):
        with pytest.raises(InputError, match="3 rectangles but"):
            rectangles_view_map(1, quads, cls, sc, CAM, ee2base, np.eye(4), Plane.horizontal(0.0))


def test_ransac_plane_with_outliers(rng):
    n = np.array([0.02, -0.03, 1.0])
    n /= np.linalg.norm(n)
    xy = rng.uniform(-300, 300, (3000, 2))
    z = (40.0 - n[0] * xy[:, 0] - n[1] * xy[:, 1]) / n[2] + rng.normal(0, 0.5, 3000)
    pts = np.c_[xy, z]
    pts[:600, 2] += rng.uniform(5, 80, 600)  # instruments and clutter above the table
    pts[600:650] = np.nan
    plane, inl = fit_plane_ransac(pts, threshold=2.0, seed=1)
    np.testing.assert_allclose(plane.normal, n, atol=2e-3)
    assert plane.offset == pytest.approx(40.0, abs=0.5)
    assert inl[650:].mean() > 0.95 and inl[:600].mean() < 0.1


def test_plane_frame_is_base_xy_for_a_horizontal_table():
    p = Plane.horizontal(20.0)
    np.testing.assert_allclose(p.to_2d([[3.0, 4.0, 20.0]]), [[3.0, 4.0]])
    np.testing.assert_allclose(p.to_3d([[3.0, 4.0]]), [[3.0, 4.0, 20.0]])
    with pytest.raises(InputError, match="vertical"):
        Plane((1.0, 0.0, 0.0), 0.0)


def test_cloud_shape_must_match_image():
    with pytest.raises(InputError, match="point cloud is 320x240"):
        check_cloud(np.zeros((240, 320, 3)), CAM, source="xyz/view_1.npy")


def test_min_area_rect_of_a_rotated_bar():
    import cv2

    m = np.zeros((100, 100), np.uint8)
    pts = cv2.boxPoints(((50, 50), (60, 10), 30)).astype(np.int32)
    cv2.fillPoly(m, [pts], 1)
    r = mask_rectangle(m)
    sides = sorted(np.linalg.norm(r - np.roll(r, 1, axis=0), axis=1))
    # fillPoly paints the outline too, so the mask is about one pixel wider on each side
    assert sides[0] == pytest.approx(11, abs=1.5) and sides[-1] == pytest.approx(61, abs=1.5)
    with pytest.raises(ValueError):
        mask_rectangle(np.zeros((5, 5)))
