import pytest

from surgvision.errors import InputError


def test_lapa_bad_xml(tmp_path):
    from surgvision.pose.lapa import read_lapa_xml

    p = tmp_path / "a.xml"
    p.write_text("<tagDocument><frame><PositionIndex> 3 </PositionIndex><tool> 1 2 3 </tool></frame></tagDocument>")
    with pytest.raises(InputError, match=r"frame\[0\].tool\[0\]"):
        read_lapa_xml(p)
    p.write_text("<tagDocument><frame>")
    with pytest.raises(InputError, match="truncated"):
        read_lapa_xml(p)


def test_lapa_repeated_frames_keep_the_first(tmp_path, caplog):
    from surgvision.pose.lapa import read_lapa_xml

    p = tmp_path / "a.xml"
    p.write_text("<tagDocument><frame><PositionIndex> 3 </PositionIndex><tool> 1 2 3 4 </tool></frame>"
                 "<frame><PositionIndex> 3 </PositionIndex><tool> 5 6 7 8 </tool></frame></tagDocument>")
    frames = read_lapa_xml(p)
    assert frames == [(3, [(1.0, 2.0, 3.0, 4.0)])]


def test_ray_exit_and_field_of_view():
    import numpy as np

    from surgvision.pose.lapa import field_of_view, ray_exit

    np.testing.assert_allclose(ray_exit((10, 10), 0.0, (0, 0, 99, 49)), [99, 10])
    np.testing.assert_allclose(ray_exit((10, 10), -np.pi / 2, (0, 0, 99, 49)), [10, 0])
    img = np.zeros((50, 60, 3), np.uint8)
    img[5:45, 8:52] = 120
    assert field_of_view(img) == (8, 5, 51, 44)


def test_lapa_stray_empty_frame_tag_is_ignored(tmp_path, caplog):
    from surgvision.pose.lapa import read_lapa_xml

    p = tmp_path / "a.xml"  # the shape of the published train.xml: an opened <frame> never closed
    p.write_text("<tagDocument><frame><PositionIndex> 3 </PositionIndex><tool> 1 2 3 4 </tool></frame>\n"
                 "<frame>\n<frame><PositionIndex> 4 </PositionIndex><tool> 5 6 7 8 </tool></frame></tagDocument>")
    with caplog.at_level("WARNING", logger="surgvision"):
        frames = read_lapa_xml(p)
    assert [f[0] for f in frames] == [3, 4]
    assert "unclosed" in caplog.text
