"""Surfaces and angles from a fitted wing template (`analyze ... --template`).

The spline path (`wingdigitizer.analysis.surface.fit_wing_surface`) interpolates the tracked
edge and vein points. With a template (seed section 2.7) the surface is instead the fitted
area-preserving model (`wingdigitizer.analysis.template_fit`): per frame

* the angles (incidence, twist, camber at the wing definition's stations) are measured on the
  model with the spline path's own definitions, so the two methods give comparable numbers:
  the model's leading and trailing edges (the outline's smallest and largest ``y`` at each
  template station ``x``) are sampled densely in 3D, the interior of the model on a grid, and
  `fit_wing_surface` builds the sections from these samples; root and long axis are the wing
  definition's (the root point as tracked, the tip where the model puts it);
* the 100 x 100 mesh is the fitted model's own (`TemplateFit.mesh`: rows of constant template
  ``x`` from root to tip, columns leading to trailing edge), not the section approximation.

`template_surfaces` turns one `TemplateFit` into one surface (or a failure reason) per frame;
`wingdigitizer.analysis.pipeline.analyze_points` calls it when given a template.
"""

from __future__ import annotations

import numpy as np

from wingdigitizer.analysis.surface import WingSurface, fit_wing_surface
from wingdigitizer.analysis.template import WingTemplate, match_feature_names

__all__ = ["TemplateWingSurface", "template_columns", "template_surfaces"]

_EDGE_SAMPLES = 40
_GRID = (16, 7)  # interior samples (span x chord) for the camber field


class TemplateWingSurface:
    """A `WingSurface` measured on the fitted template, whose mesh is the template's own.

    Everything but `mesh` and `mesh_stations` is delegated to ``sections_surface`` (the
    `WingSurface` built from the model's samples).
    """

    def __init__(self, sections_surface: WingSurface, model, ctrl: np.ndarray) -> None:
        self.sections_surface = sections_surface
        self.model = model
        self.ctrl = np.asarray(ctrl, float)

    def __getattr__(self, name):  # delegate the WingSurface interface
        if name in ("sections_surface", "model", "ctrl"):
            raise AttributeError(name)
        return getattr(self.sections_surface, name)

    def mesh(self, n_span: int = 100, n_chord: int = 100) -> np.ndarray:
        """The fitted model's mesh (n_span, n_chord, 3) mm, root to tip, LE to TE."""
        return self.model.mesh(self.ctrl, (n_span, n_chord))

    def mesh_stations(self, n_span: int) -> np.ndarray:
        """Station (fraction of the root-to-tip length) of each mesh row: the mean station
        of its points, kept within the measured span range."""
        m = self.mesh(n_span, 9)
        s = self.sections_surface.station_of(m.reshape(-1, 3)).reshape(n_span, 9).mean(1)
        return np.clip(s, *self.sections_surface.span_range)


def template_columns(template: WingTemplate, names, wing) -> tuple[list[int], list[int]]:
    """Columns (in ``names``) of the template's features and of the outline points.

    The features are matched by name: every template feature must be one of the project's
    points (else `InputError` listing the names missing on either side). The outline points
    are the wing definition's leading- and trailing-edge points that are not features
    (matched to the model's outline by closest point).
    """
    names = list(names)
    feats = set(template.features)
    # Project points that are not features (edges, veins, body, other wings) are allowed;
    # every feature must be there.
    cols = match_feature_names(template, names, outline_names=[n for n in names if n not in feats])
    outline = [n for n in (*wing.leading_edge, *wing.trailing_edge) if n not in feats]
    return cols, [names.index(n) for n in outline]


def _sections_from_model(model, ctrl, root, side, chordlines, sagittal_normal):
    t = model.template
    x0, x1 = t.span_range
    x = np.linspace(x0, x1, _EDGE_SAMPLES + 1)[:-1]
    le_y, te_y = t.chord_at(x)
    le = model.surface(ctrl, np.stack([x, le_y], -1))
    te = model.surface(ctrl, np.stack([x, te_y], -1))
    tl, tt = t.chord_at(np.array([x1]))
    tip = model.surface(ctrl, np.array([[x1, 0.5 * (tl[0] + tt[0])]]))[0]
    xs = np.linspace(x0, x1, _GRID[0] + 2)[1:-1]
    a, b = t.chord_at(xs)
    f = np.linspace(0.0, 1.0, _GRID[1] + 2)[1:-1]
    gy = a[:, None] + f[None, :] * (b - a)[:, None]
    grid = np.stack([np.broadcast_to(xs[:, None], gy.shape), gy], -1).reshape(-1, 2)
    interior = model.surface(ctrl, grid)
    return fit_wing_surface(
        root=root,
        tip=tip,
        leading_edge=le,
        trailing_edge=te,
        surface=interior,
        side=side,
        chordlines=chordlines,
        sagittal_normal=sagittal_normal,
    )


def template_surfaces(fit, root: np.ndarray, wing, sagittal: np.ndarray) -> list:
    """One `TemplateWingSurface` or a reason (str) per frame of a `TemplateFit`.

    ``root`` (F, 3) is the wing's root point per frame (filtered), ``sagittal`` (F, 3) the
    sagittal normals (used with sagittal chordlines).
    """
    out: list = []
    for f in range(fit.n_frames):
        if not fit.fitted[f]:
            out.append("template not fitted (fewer than 3 features reconstructed)")
            continue
        if not np.isfinite(root[f]).all():
            out.append(f"root {wing.root!r} not reconstructed")
            continue
        s = _sections_from_model(
            fit.model, fit.ctrl[f], root[f], wing.side, wing.chordlines, sagittal[f]
        )
        out.append(TemplateWingSurface(s, fit.model, fit.ctrl[f]) if s else s.reason)
    return out
