"""The flat wing template: JSON round trip, checks on bad input, creation from image clicks."""

from __future__ import annotations

import json

import numpy as np
import pytest

from wingdigitizer.analysis.template import (
    WingTemplate,
    example_template_path,
    load_template,
    match_feature_names,
    outline_self_crossing,
    save_template,
    template_from_image_clicks,
    template_from_wing_scene,
)
from wingdigitizer.errors import InputError
from wingdigitizer.synthetic.wing import WingScene

SQUARE = [[0, 0], [10, 0], [10, 5], [0, 5]]


def _write(tmp_path, d, name="t.json"):
    p = tmp_path / name
    p.write_text(json.dumps(d))
    return p


def test_example_templates_load_and_match_the_demo_points():
    t = load_template(example_template_path("locust_hindwing"))
    scene = WingScene()
    # The demo project's points: m01..m30 and tip (wingdigitizer.synthetic.demo).
    cols = match_feature_names(t, list(scene.marker_names) + ["tip"])
    assert cols == list(range(31))
    np.testing.assert_allclose(t.feature_xy[:30], scene.marker_wing, atol=1e-6)
    # The planform's area by the shoelace formula vs the analytic integral of the chord.
    s = np.linspace(0, scene.span, 20001)
    exact = np.trapezoid(scene.chord(s), s)
    assert abs(t.area / exact - 1) < 2e-3  # measured 1.5e-4 (160-point polygon)
    h = load_template(example_template_path("hoverfly_wing"))
    assert len(h.features) == 12 and len(h.veins) >= 6
    assert 20 < h.area < 40  # a ~10 mm hoverfly wing: measured 28.7 mm^2


def test_json_round_trip(tmp_path):
    t = template_from_wing_scene(n_outline=80)
    p = save_template(t, tmp_path / "wing.json")
    u = load_template(p)
    assert u.feature_names == t.feature_names and list(u.veins) == list(t.veins)
    np.testing.assert_allclose(u.outline, t.outline, atol=1e-6)
    np.testing.assert_allclose(u.feature_xy, t.feature_xy, atol=1e-6)
    assert u.path == str(p)


def test_chord_at_square_and_planform():
    t = WingTemplate("sq", SQUARE, {"a": [2, 2]})
    le, te = t.chord_at([0.0, 3.0, 10.0])
    np.testing.assert_allclose(le, 0) and np.testing.assert_allclose(te, 5)
    w = WingScene()
    tw = template_from_wing_scene(w, n_outline=400)
    s = np.linspace(1, 44, 9)
    le, te = tw.chord_at(s)
    np.testing.assert_allclose(le, w.leading_edge(s), atol=0.02)
    np.testing.assert_allclose(te, w.trailing_edge(s), atol=0.05)


def test_self_crossing_outline_is_refused(tmp_path):
    bow_tie = [[0, 0], [10, 5], [10, 0], [0, 5]]
    assert outline_self_crossing(np.array(bow_tie)) is not None
    assert outline_self_crossing(np.array(SQUARE, float)) is None
    p = _write(tmp_path, {"outline": bow_tie, "features": {"a": [5, 1]}})
    with pytest.raises(InputError, match=r"t\.json.*outline crosses itself"):
        load_template(p)


@pytest.mark.parametrize(
    "doc, match",
    [
        ({"features": {"a": [1, 1]}}, r"missing key 'outline'"),
        ({"outline": SQUARE}, r"missing key 'features'"),
        ({"outline": SQUARE, "features": {}}, r"features must be a non-empty"),
        ({"outline": SQUARE, "features": {"a": [1]}}, r"features\['a'\]"),
        (
            {"outline": [[0, 0], [1, 1]], "features": {"a": [1, 1]}},
            r"outline must be a list of at least 3",
        ),
        ({"outline": SQUARE, "features": {"a": [1, 1]}, "units": "px"}, r"'scale' is missing"),
        (
            {
                "outline": SQUARE,
                "features": {"a": [1, 1]},
                "units": "px",
                "scale": {"bar_px": [[0, 0], [10, 0]]},
            },
            r"missing key scale\.'bar_mm'",
        ),
        ({"outline": SQUARE, "features": {"a": [1, 1]}, "units": "inch"}, r"units must be"),
        ({"outline": SQUARE, "features": {"a": [20, 20]}}, r"none of the features lies inside"),
        ({"outline": SQUARE, "features": {"a": [1, 1]}, "version": 7}, r"version 7"),
    ],
)
def test_bad_template_files_name_file_and_key(tmp_path, doc, match):
    p = _write(tmp_path, doc, "bad.json")
    with pytest.raises(InputError, match=r"bad\.json: .*" + match):
        load_template(p)


def test_unreadable_files(tmp_path):
    with pytest.raises(InputError, match="no such wing template"):
        load_template(tmp_path / "nope.json")
    p = tmp_path / "x.json"
    p.write_text("{not json")
    with pytest.raises(InputError, match=r"x\.json: not valid JSON \(line 1"):
        load_template(p)


def test_features_must_match_the_projects_points():
    t = WingTemplate("sq", SQUARE, {"a": [1, 1], "b": [2, 2], "c": [3, 3]}, path="w.json")
    assert match_feature_names(t, ["x", "c", "a", "b"], outline_names=["x"]) == [2, 3, 1]
    with pytest.raises(
        InputError, match=r"w\.json: .*3 features and the project 2.*not in the project: c"
    ):
        match_feature_names(t, ["a", "b"])
    with pytest.raises(InputError, match=r"not in the template: d"):
        match_feature_names(t, ["a", "b", "c", "d"])
    with pytest.raises(InputError, match=r"not in the project: c.*not in the template: C"):
        match_feature_names(t, ["a", "b", "C"])


def test_template_from_image_clicks_scale_and_axis():
    # A 40 x 10 mm rectangle photographed at 12.5 px/mm, tip to the upper right (rotated 30 deg).
    ppm, ang = 12.5, np.radians(-30.0)  # image y is down: -30 deg turns the tip up on screen
    e1 = np.array([np.cos(ang), np.sin(ang)])
    e2 = np.array([-e1[1], e1[0]])
    root = np.array([200.0, 600.0])
    to_px = lambda xy: root + ppm * (xy[..., :1] * e1 + xy[..., 1:] * e2)  # noqa: E731
    mm = np.array([[0, 0], [40, 0], [40, 10], [0, 10]], float)
    bar = np.array([[50.0, 900.0], [50.0 + 5 * ppm, 900.0]])  # a 5 mm bar
    t = template_from_image_clicks(
        outline_px=to_px(mm),
        features_px={"f1": to_px(np.array([10.0, 4.0]))},
        scale_bar_px=bar,
        scale_bar_mm=5.0,
        root_px=to_px(np.zeros(2)),
        tip_px=to_px(np.array([40.0, 0.0])),
        veins_px={"v": to_px(np.array([[1.0, 1], [30, 2]]))},
        image="wing.png",
    )
    np.testing.assert_allclose(t.outline, mm, atol=1e-9)
    np.testing.assert_allclose(t.features["f1"], [10, 4], atol=1e-9)
    np.testing.assert_allclose(t.veins["v"], [[1, 1], [30, 2]], atol=1e-9)
    assert abs(t.area - 400.0) < 1e-9
    m = template_from_image_clicks(
        outline_px=to_px(mm),
        features_px={"f1": to_px(np.array([10.0, 4.0]))},
        scale_bar_px=bar,
        scale_bar_mm=5.0,
        root_px=to_px(np.zeros(2)),
        tip_px=to_px(np.array([40.0, 0.0])),
        mirror=True,
    )
    np.testing.assert_allclose(m.features["f1"], [10, -4], atol=1e-9)
    # Halving the bar's stated length doubles every length.
    h = template_from_image_clicks(
        outline_px=to_px(mm),
        features_px={"f1": to_px(np.array([10.0, 4.0]))},
        scale_bar_px=bar,
        scale_bar_mm=10.0,
    )
    assert abs(h.area - 4 * 400.0) < 1e-6


def test_image_clicks_without_a_scale_are_refused():
    kw = dict(outline_px=SQUARE, features_px={"a": [1, 1]})
    with pytest.raises(InputError, match=r"scan\.png: no scale"):
        template_from_image_clicks(
            **kw, scale_bar_px=[[0, 0], [10, 0]], scale_bar_mm=None, image="scan.png"
        )
    with pytest.raises(InputError, match="both of its ends"):
        template_from_image_clicks(**kw, scale_bar_px=[[0, 0]], scale_bar_mm=1.0)
    with pytest.raises(InputError, match="root and the tip"):
        template_from_image_clicks(
            **kw, scale_bar_px=[[0, 0], [10, 0]], scale_bar_mm=1.0, root_px=[0, 0]
        )
