import json

import numpy as np
import pytest

from surgvision.errors import InputError
from surgvision.pose.model import EndEffector, RPMModel, Shaft, load_model


def small_model(rng):
    ee = [EndEffector(rng.normal(size=(6, 6, 10)).astype(np.float32), np.array([[0, 3], [1, 3]]),
                      np.array([[3.0, 0.5], [3.0, 3.0], [1.0, 5.5], [5.0, 5.5], [np.nan, np.nan]]),
                      [np.array([[3.0, 3.0], [1.0, 5.5]])], 0),
          EndEffector(rng.normal(size=(5, 7, 10)).astype(np.float32), np.array([[2, 0]]),
                      np.full((5, 2), 2.0), [], 1)]
    shafts = [Shaft(rng.normal(size=(3, 3, 10)).astype(np.float32), a) for a in (0.0, 1.2, -2.0)]
    bias = np.array([[0.1, -np.inf, 0.3], [-np.inf, -0.2, -np.inf]])
    return RPMModel(ee, shafts, bias)


def test_round_trip(tmp_path, rng):
    m = small_model(rng)
    m.save(tmp_path / "tool")
    r = load_model(tmp_path / "tool")
    assert len(r.end_effectors) == 2 and len(r.shafts) == 3
    for a, b in zip(m.end_effectors, r.end_effectors):
        np.testing.assert_array_equal(a.template, b.template)
        np.testing.assert_array_equal(a.anchors, b.anchors)
        np.testing.assert_array_equal(a.keypoints, b.keypoints)
        assert len(a.skeleton) == len(b.skeleton) and a.resolution == b.resolution
    np.testing.assert_array_equal(m.bias, r.bias)
    assert [s.angle for s in r.shafts] == [0.0, 1.2, -2.0]
    assert r.pooling == {"rule": "partNbest", "n_best": 6, "n_star": 3}


def test_links_must_point_somewhere(rng):
    m = small_model(rng)
    with pytest.raises(InputError, match=r"bias\[1\].*links to no shaft"):
        RPMModel(m.end_effectors, m.shafts, np.array([[0.1, 0, 0], [-np.inf] * 3]))
    with pytest.raises(InputError, match="bias must be"):
        RPMModel(m.end_effectors, m.shafts, np.zeros((2, 2)))


def test_refuses_other_versions_and_truncated_files(tmp_path, rng):
    m = small_model(rng)
    npz, js = m.save(tmp_path / "tool")
    meta = json.loads(js.read_text())
    meta["version"] = 99
    js.write_text(json.dumps(meta))
    with pytest.raises(InputError, match="version 99"):
        load_model(tmp_path / "tool")
    m.save(tmp_path / "tool")
    data = npz.read_bytes()
    npz.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match="tool.npz.*corrupt or truncated"):
        load_model(tmp_path / "tool")


def test_bad_fields_are_named(tmp_path, rng):
    m = small_model(rng)
    m.save(tmp_path / "tool")
    meta = json.loads((tmp_path / "tool.json").read_text())
    meta["pooling"]["rule"] = "max"
    (tmp_path / "tool.json").write_text(json.dumps(meta))
    with pytest.raises(InputError, match="pooling.rule"):
        load_model(tmp_path / "tool")
    with pytest.raises(InputError, match=r"end_effectors\[0\].template"):
        bad = small_model(rng)
        bad.end_effectors[0].template[0, 0, 0] = np.nan
        RPMModel(bad.end_effectors, bad.shafts, bad.bias)
