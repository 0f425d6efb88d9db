"""nav2 map files, the signed EDF, the footprint and PiecewisePolynomial."""
import cv2
import numpy as np
import pytest
import yaml

from agile_nav.planning.footprint import Footprint
from agile_nav.gridmap import DistanceField, GridMap
from agile_nav.planning.trajectory import PiecewisePolynomial


def box_map(res=0.05):
    # 10 x 5 m map, one 1 x 1 m box centred on the world origin
    occ = np.zeros((100, 200), bool)
    occ[40:60, 90:110] = True
    return GridMap(occ, res, (-5.0, -2.5))


def write_map(tmp_path, img, **meta):
    cv2.imwrite(str(tmp_path / "m.png"), img)
    doc = {"image": "m.png", "resolution": 0.1, "origin": [1.0, 2.0, 0.0], "negate": 0,
           "occupied_thresh": 0.65, "free_thresh": 0.196}
    doc.update(meta)
    (tmp_path / "m.yaml").write_text(yaml.safe_dump(doc))
    return tmp_path / "m.yaml"


def test_nav2_roundtrip_pgm_and_png(tmp_path):
    gm = box_map()
    gm.occupied[0, 0] = True  # lower-left corner cell marks the row flip
    for fmt in ("pgm", "png"):
        path = gm.save_nav2(tmp_path / f"map_{fmt}.yaml", image_format=fmt)
        back = GridMap.load_nav2(path)
        assert back.resolution == gm.resolution and back.origin_xy == gm.origin_xy
        np.testing.assert_array_equal(back.occupied, gm.occupied)
    img = cv2.imread(str(tmp_path / "map_pgm.pgm"), cv2.IMREAD_UNCHANGED)
    assert img[-1, 0] == 0 and img[0, 0] == 254  # image bottom-left is the lowest-y first cell


def test_nav2_trinary_negate_unknown(tmp_path):
    img = np.array([[0, 254, 205]], np.uint8)  # occupied, free, unknown (top row = highest y)
    path = write_map(tmp_path, img)
    assert GridMap.load_nav2(path, unknown_is_occupied=True).occupied.tolist() == [[True, False, True]]
    gm = GridMap.load_nav2(path, unknown_is_occupied=False)
    assert gm.occupied.tolist() == [[True, False, False]]
    assert gm.unknown.tolist() == [[False, False, True]]
    assert gm.origin_xy == (1.0, 2.0) and gm.resolution == 0.1
    neg = GridMap.load_nav2(write_map(tmp_path, img, negate=1), unknown_is_occupied=False)
    assert neg.occupied.tolist() == [[False, True, True]]  # negated: 205 reads as 0.80 occupancy


def test_nav2_scale_mode_and_bad_files(tmp_path):
    img = np.array([[0, 128, 250]], np.uint8)
    gm = GridMap.load_nav2(write_map(tmp_path, img, mode="scale"), unknown_is_occupied=False)
    # 128 -> occupancy 0.498 lies between the thresholds: scaled to 99*(0.498-0.196)/0.454 = 66 >= 50
    assert gm.occupied.tolist() == [[True, True, False]]
    with pytest.raises(ValueError, match="mode"):
        GridMap.load_nav2(write_map(tmp_path, img, mode="weird"))
    (tmp_path / "bad.yaml").write_text("resolution: 0.1\n")
    with pytest.raises(ValueError, match="image"):
        GridMap.load_nav2(tmp_path / "bad.yaml")
    with pytest.raises(ValueError, match="cannot read"):
        GridMap.load_nav2(tmp_path / "missing.yaml")


def test_edf_signed_values_and_out_of_map():
    edf = DistanceField.from_gridmap(box_map())
    # box occupies [-0.5, 0.5]^2; map spans x [-5, 5], y [-2.5, 2.5] and its edge is a wall
    pts = np.array([[1.0, 0.0], [0.0, 1.2], [0.5, 0.0], [0.0, 0.0], [-4.0, 0.0], [-5.3, 0.0], [0, 3.0]])
    d, _ = edf.query(pts)
    np.testing.assert_allclose(d[:3], [0.5, 0.7, 0.0], atol=0.03)
    assert -0.5 <= d[3] < -0.4
    np.testing.assert_allclose(d[4], 1.0, atol=0.03)  # 1 m from the left edge
    assert d[5] < -0.25 and d[6] < -0.45  # outside: negative, more so farther out


def test_edf_gradient_matches_finite_differences():
    edf = DistanceField.from_gridmap(box_map())
    rng = np.random.default_rng(3)
    xy = rng.uniform([-5.5, -3.0], [5.5, 3.0], (2000, 2))
    d, g = edf.query(xy)
    eps = 1e-6
    fd = np.column_stack([(edf.query(xy + [eps, 0])[0] - edf.query(xy - [eps, 0])[0]) / (2 * eps),
                          (edf.query(xy + [0, eps])[0] - edf.query(xy - [0, eps])[0]) / (2 * eps)])
    # bilinear is only C0 across cell-centre lines: demand agreement away from the few kinks
    close = np.all(np.abs(fd - g) < 1e-5, axis=1)
    assert close.mean() > 0.98
    # right of the box the field grows along +x at unit rate
    _, g_right = edf.query(np.column_stack([np.linspace(0.8, 2.0, 20), np.zeros(20)]))
    np.testing.assert_allclose(g_right, np.tile([1.0, 0.0], (20, 1)), atol=1e-3)


def test_footprint_covers_rectangle_and_gradient():
    fp = Footprint.from_rectangle(0.5, 0.3, 3, margin=0.05)
    corners = np.array([[0.25, 0.15], [-0.25, 0.15], [0.25, -0.15], [-0.25, -0.15], [0, 0.15]])
    inside = np.hypot(corners[:, None, 0] - fp.circles[None, :, 0],
                      corners[:, None, 1] - fp.circles[None, :, 1]) <= fp.circles[None, :, 2] + 1e-9
    assert inside.any(axis=1).all()
    edf = DistanceField.from_gridmap(box_map())
    # a robot 0.6 m right of the box: free sideways (half-width 0.15 + r overhang), in collision lengthwise
    c_side = fp.clearance(edf, [1.0], [0.0], [np.pi / 2])[0]
    c_long = fp.clearance(edf, [1.0], [0.0], [0.0])[0]
    assert c_side > c_long
    assert fp.is_free(edf, [1.0], [0.0], [np.pi / 2])[0] and not fp.is_free(edf, [0.8], [0.0], [0.0])[0]
    rng = np.random.default_rng(0)
    n = 500
    x, y, yaw = rng.uniform(-3, 3, n), rng.uniform(-2, 2, n), rng.uniform(-np.pi, np.pi, n)
    c, g = fp.clearance_and_grad(edf, x, y, yaw)
    for k in range(3):
        e = np.zeros(3)
        e[k] = 1e-6
        fd = (fp.clearance(edf, x + e[0], y + e[1], yaw + e[2])
              - fp.clearance(edf, x - e[0], y - e[1], yaw - e[2])) / 2e-6
        assert np.mean(np.abs(fd - g[:, k]) < 1e-4) > 0.97
    # the fast all-free test agrees with the exact per-pose check
    exact = c >= fp.margin
    assert all(fp.all_free(edf, x[i], y[i], yaw[i]) == exact[i] for i in range(n))


def test_piecewise_polynomial_hermite_and_derivatives():
    times = [0.0, 1.0, 2.5]
    pos = np.array([[0, 0, 0], [1, 2, 0.5], [3, 1, -1.0]])
    vel = np.array([[0, 0, 0], [1, -1, 0.2], [0, 0, 0]])
    pp = PiecewisePolynomial.from_cubic_hermite(times, pos, vel)
    assert pp.num_segments == 2 and pp.order == 3 and pp.duration == pytest.approx(2.5)
    p, v, a = pp.sample(times)
    np.testing.assert_allclose(p, pos, atol=1e-12)
    np.testing.assert_allclose(v, vel, atol=1e-12)
    t = np.linspace(0.01, 2.49, 50)
    e = 1e-6
    np.testing.assert_allclose((pp.evaluate(t + e) - pp.evaluate(t - e)) / (2 * e), pp.evaluate(t, 1),
                               atol=1e-6)
    np.testing.assert_allclose((pp.evaluate(t + e, 2) - pp.evaluate(t - e, 2)) / (2 * e), pp.sample_jerk(t),
                               atol=1e-5)
    tu, pu, _, _ = pp.sample_uniform(0.4)
    assert tu[0] == 0 and tu[-1] == pytest.approx(2.5) and np.all(np.diff(tu) > 0) and len(pu) == len(tu)
    back = PiecewisePolynomial.from_dict(pp.to_dict())
    np.testing.assert_allclose(back.evaluate(t), pp.evaluate(t))


def test_resampled_keeps_every_obstacle():
    rng = np.random.default_rng(4)
    occ = rng.random((37, 53)) < 0.05
    gm = GridMap(occ, 0.05, (1.0, -2.0))
    coarse = gm.resampled(0.12)
    assert coarse.resolution == 0.12 and coarse.origin_xy == gm.origin_xy
    assert coarse.size_xy[0] >= gm.size_xy[0] and coarse.size_xy[1] >= gm.size_xy[1]
    xs, ys = gm.cell_centers()
    centres = np.column_stack([np.tile(xs, len(ys)), np.repeat(ys, len(xs))])[occ.ravel()]
    rc = coarse.world_to_cell(centres)
    assert coarse.occupied[rc[:, 0], rc[:, 1]].all()  # every occupied source cell stays covered
    fine = gm.resampled(0.025)
    np.testing.assert_array_equal(fine.occupied, np.repeat(np.repeat(occ, 2, axis=0), 2, axis=1))
    assert gm.resampled(0.05) is gm
