import math

import numpy as np
import pytest

from formation4d import formations as F
from formation4d.errors import InputError


def _spacings(p):
    from scipy.spatial.distance import pdist

    return pdist(p)


def test_line_circle_triangle_grid_sphere_shapes():
    ln = F.line(10, 7.0, center_m=(1, 2), altitude_m=20)
    assert ln.shape == (10, 3) and np.allclose(ln[:, 2], 20) and np.allclose(np.diff(ln[:, 0]), 7.0)
    assert ln[:, 0].mean() == pytest.approx(1) and np.allclose(ln[:, 1], 2)
    c = F.circle(10, 15.0, center_m=(0, 15), altitude_m=20)
    assert np.allclose(np.hypot(c[:, 0], c[:, 1] - 15), 15.0)
    assert c[0] == pytest.approx([0, 30, 20])  # first slot due north
    assert _spacings(c).min() == pytest.approx(2 * 15 * math.sin(math.pi / 10))
    t = F.triangle(10, 30.0, altitude_m=20)
    r = 30 / math.sqrt(3)
    for v in ([0, r], [r * math.sin(2 * math.pi / 3), r * math.cos(2 * math.pi / 3)]):
        assert np.min(np.hypot(t[:, 0] - v[0], t[:, 1] - v[1])) < 1e-9  # vertices are slots
    assert _spacings(t).min() == pytest.approx(30 / 4)  # 3 interior slots on the first side
    g = F.grid(12, 3.0, columns=4)
    assert _spacings(g).min() == pytest.approx(3.0) and np.ptp(g[:, 0]) == pytest.approx(9)
    s = F.sphere(200, 20.0, altitude_m=50)
    assert np.allclose(np.linalg.norm(s - [0, 0, 50], axis=1), 20.0)
    assert _spacings(s).min() > 0.5 * 20 * math.sqrt(4 * math.pi / 200)


def test_heading_rotates_clockwise():
    ln = F.line(2, 10.0, heading_deg=90)  # east-west line turned 90 deg clockwise: now north-south
    assert ln[:, 0] == pytest.approx([0, 0], abs=1e-12)
    assert ln[0, 1] == pytest.approx(5.0) and ln[1, 1] == pytest.approx(-5.0)


def test_generator_parameter_errors():
    with pytest.raises(InputError, match=r"^n must be a positive integer, got 0$"):
        F.line(0, 5)
    with pytest.raises(InputError, match=r"^radius_m must be a positive finite number, got nan$"):
        F.circle(5, float("nan"))
    with pytest.raises(InputError, match=r"^a triangle needs n >= 3 slots \(its vertices\), got 2$"):
        F.triangle(2, 10)


def test_csv_errors(tmp_path):
    p = tmp_path / "f.csv"
    p.write_text("x,y\n1,2\n")
    with pytest.raises(InputError, match=r"f\.csv: missing column z \(header must include x,y,z, got x,y\)$"):
        F.from_csv(p)
    p.write_text("x,y,z\n1,2,3\n4,nan,6\n")
    with pytest.raises(InputError, match=r"f\.csv: line 3 column y: not a finite number \('nan'\)$"):
        F.from_csv(p)
    p.write_text("x,y,z\n1,2,3\n4,abc,6\n")
    with pytest.raises(InputError, match=r"f\.csv: line 3 column y: not a number \('abc'\)$"):
        F.from_csv(p)
    p.write_text("x,y,z\n")
    with pytest.raises(InputError, match=r"f\.csv: no slots after the header$"):
        F.from_csv(p)
    with pytest.raises(InputError, match=r"nope\.csv: no such file$"):
        F.from_csv(tmp_path / "nope.csv")
    p.write_text("z,x,y,colour\n3,1,2,red\n")  # column order and extra columns are fine
    assert F.from_csv(p).tolist() == [[1.0, 2.0, 3.0]]


def test_check_formation_errors():
    with pytest.raises(InputError, match=r"^F1: expected 3 slots \(one per UAV\), got 2$"):
        F.check_formation(np.zeros((2, 3)) + [[0, 0, 0], [9, 0, 0]], 3, 5.0, "F1")
    pts = np.array([[0, 0, 0], [10, 0, 0], [10, 3, 0.0]])
    with pytest.raises(InputError, match=r"^F1: slots 2 and 3 are 3\.000 m apart, closer than the safe distance 5 m$"):
        F.check_formation(pts, 3, 5.0, "F1")
    with pytest.raises(InputError, match=r"^F1: expected \(N, 3\) points, got \(3, 2\)$"):
        F.check_formation(np.zeros((3, 2)), 3, 5.0, "F1")
    # exactly the safe distance apart is allowed
    assert F.check_formation(np.array([[0, 0, 0], [5.0, 0, 0]]), 2, 5.0, "F1").shape == (2, 3)
