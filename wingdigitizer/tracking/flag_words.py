"""A flag's reason in a few words, for the review queue's column (the full sentence stays in
its tooltip and the detail line under the queue).

The outline matcher (`wingdigitizer.tracking.outline`, ``OutlineMatcher._finish`` and the
checks it calls) and the trackers (`wingdigitizer.tracking.reference` ``REASON_*``,
`wingdigitizer.tracking.predictive` ``_WHY_TEXT``) write a sentence: what is wrong, its
measure, and which cameras the 3D point came from. A biologist scanning a queue of hundreds
needs the kind and its number in view; `short_reason` gives them, from the sentence itself
(one table of patterns; no Qt, so a script's listing can use it too). A sentence it does not
know is cut at its first clause, never dropped.

Examples
--------
>>> short_reason("edge direction ill-defined (coherence 0.61 < 0.8: a corner or a junction); "
...              "3D from cam1+cam3")
'corner, coh 0.61'
>>> short_reason("disagrees with the other cameras: 3.4 px (2.6 sd) from where they place it; "
...              "3D from cam1+cam2")
'disagrees 3.4 px'
>>> short_reason("poor match (score 0.41)")
'poor match 0.41'
"""

from __future__ import annotations

import re

__all__ = ["SHORT_MAX", "short_reason"]

#: Longest short form the fallback gives, characters (the table's are shorter: the dock's
#: Flag column shows about 17 at its default width).
SHORT_MAX = 24

_NUM = r"([-+]?\d+(?:\.\d+)?)"
_CAM = r"([^\s:;()]+)"

#: (pattern matched at the start of the reason, short form with the pattern's groups), first
#: match wins. Outline matcher first, then the trackers.
_TABLE: tuple[tuple[re.Pattern[str], str], ...] = tuple(
    (re.compile(p), s)
    for p, s in (
        # -- outline matcher (tracking/outline.py)
        (rf"shallow crossing {_NUM} deg", "shallow {0}°"),
        (rf"edge direction ill-defined \(coherence {_NUM}", "corner, coh {0}"),
        (r"edge direction ill-defined", "corner"),
        (r"a step where a line was clicked", "step, not line"),
        (rf"edge position uncertain \(\+-{_NUM} px", "edge ±{0} px"),
        (r"edge position uncertain", "edge not fitted"),
        (rf"disagrees with the other cameras: {_NUM} px", "disagrees {0} px"),
        (rf"its 3D point \(from [^)]*\) falls off the wing in {_CAM}:", "off wing in {0}"),
        (rf"{_CAM} sees the wing edge-on at the click", "edge-on in {0}"),
        (rf"only {_CAM} sees an edge of the", "only {0}: unconfirmed"),
        (r"no edge along \S+ curve lies on the other cameras' silhouettes", "off silhouettes"),
        (r"not checked against the wing's silhouette", "unchecked (no bg)"),
        (rf"no edge in {_CAM} agrees with the other cameras", "no edge agrees in {0}"),
        # -- trackers (tracking/reference.py REASON_*, tracking/predictive.py _WHY_TEXT)
        (rf"RPE {_NUM} px above the threshold", "RPE {0} px"),
        (rf"RPE {_NUM} px", "RPE {0} px"),
        (rf"{_NUM} px from where the other cameras put it", "{0} px off others"),
        (rf"poor match \((?:score|NCC) {_NUM}\)", "poor match {0}"),
        (r"ambiguous", "ambiguous"),
        (rf"{_NUM} px from the prediction", "{0} px off prediction"),
        (r"the wing is seen nearly edge-on", "edge-on"),
        (r"seen by this camera only on this frame", "one camera only"),
        (r"found again from the wing's estimated motion", "found again (motion)"),
        (r"much darker or brighter around it", "lighting changed"),
        (r"found again here, but the cameras that kept", "found again, disagree"),
        (r"off the wing's shape", "off wing shape"),
        (rf"matches its template worse than it usually does \(score {_NUM}", "worse match {0}"),
        (rf"the guide is {_NUM} mm off", "guide {0} mm off"),
    )
)


def short_reason(reason: str) -> str:
    """``reason`` (a matcher's or a tracker's flag sentence) in a few words: its kind and its
    measure, e.g. ``"shallow crossing 9.8°"``, ``"disagrees 3.4 px"``, ``"poor match 0.41"``.
    "" for "". A reason the table does not know: its first clause, cut to `SHORT_MAX`."""
    text = reason.strip()
    if text.startswith("outline: "):
        text = text[9:]
    if not text:
        return ""
    for pat, short in _TABLE:
        m = pat.match(text)
        if m:
            return short.format(*m.groups())
    head = re.split(r"[;:(]", text, maxsplit=1)[0].strip() or text
    return head if len(head) <= SHORT_MAX else head[: SHORT_MAX - 1].rstrip() + "…"
