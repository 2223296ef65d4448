"""A corpus project analyses out of the box (issue 23): it carries the paper's three body points
and the root and edges, and `corpus.analysis_wing` (a rendered folder's ``wing.json``) is its
wing definition."""

from __future__ import annotations

import numpy as np
import pytest

from wingdigitizer.analysis.angles import wrap_deg
from wingdigitizer.analysis.pipeline import analyze_project
from wingdigitizer.analysis.wingdef import wing_definition_from_dict
from wingdigitizer.errors import InputError
from wingdigitizer.synthetic import corpus
from wingdigitizer.synthetic.corpus_scene import BODY_POINT_NAMES


def test_corpus_project_analyses_with_its_wing_definition():
    seq = corpus.render("fly_bare_edge", images=False, frames=60)
    # every feature clicked in every frame, as after `track` (0.3 px clicks)
    s = corpus.make_session(seq, digitized_frames=range(seq.n_frames))
    names = s.point_names
    assert set(BODY_POINT_NAMES) < set(names)
    assert {"antennae_base", "labrum_tip", "tail"} <= set(BODY_POINT_NAMES)
    assert {"root", "le01", "te01"} < set(names)
    d = corpus.analysis_wing(seq)
    assert d["chordlines"] == "perpendicular-to-long-axis"  # free flight: the hoverfly's
    r = analyze_project(s, wing_definition_from_dict(d))
    assert r.valid.all() and r.body is not None
    tr = seq.truth
    # the body frame of the exact points is the scene's body pose; at 0.3 px (measured RMS
    # pitch 0.013, yaw 0.014, bank 0.13 deg; the goal 0.3)
    for got, key in ((r.body.pitch_deg, "body_pitch"), (r.body.yaw_deg, "body_yaw")):
        assert np.sqrt(np.mean(wrap_deg(got - tr[key]) ** 2)) < 0.05, key
    assert np.sqrt(np.mean(wrap_deg(r.body.bank_deg - tr["body_roll"]) ** 2)) < 0.3
    # the wing's incidence is measured in every frame at every station
    assert np.isfinite(r.incidence).all()
    # without the edges the definition names points the project lacks: a clear error
    with pytest.raises(InputError, match="root"):
        analyze_project(corpus.make_session(seq, edges=False), wing_definition_from_dict(d))
