"""Results that cannot be right: the reasons a calibration is refused (issue 24).

`absurd_reasons` reads a calibration report (grid, board, points, control, wand or
self-calibration) and lists what makes it unusable:

- the adjustment did not converge;
- a camera's principal distance, principal point or aspect ratio has a standard error
  above `MAX_RELATIVE_SE` (5%) of the principal distance (of 1 for the aspect ratio);
- a wand's length, triangulated freely frame by frame, has an SD above `MAX_WAND_SD` (10%)
  of the given length;
- a control object's 3D error is more than `MAX_3D_OVER_EXPECTED` times the error its
  RPE implies at the object's distance (a fit that is consistent in the images but not in
  space: wrong matches that the adjustment made fit).

The command line refuses such a result (exit code 2, nothing written) unless ``--force``
is given (`wingdigitizer.cli.options.write_unless_absurd`); the GUI shows it as a warning.
"""

from __future__ import annotations

__all__ = [
    "MAX_3D_OVER_EXPECTED",
    "MAX_RELATIVE_SE",
    "MAX_WAND_SD",
    "absurd_reasons",
]

MAX_RELATIVE_SE = 0.05
MAX_WAND_SD = 10.0  # percent
MAX_3D_OVER_EXPECTED = 10.0


def _se(entry) -> float | None:
    if not isinstance(entry, dict):
        return None
    se = entry.get("std_error")
    return None if se is None else float(se)


def absurd_reasons(report: dict) -> list[str]:
    """Why the calibration of ``report`` cannot be right (empty when nothing is wrong)."""
    out: list[str] = []
    opt = report.get("optimizer") or {}
    if opt and opt.get("converged") is False:
        why = f" ({opt['reason']})" if opt.get("reason") else ""
        out.append(f"the adjustment did not converge{why}")
    for name, par in (report.get("parameters") or {}).items():
        if name.startswith("_") or not isinstance(par, dict) or "c" not in par:
            continue
        c = float(par["c"]["value"])
        for p in ("c", "u0", "v0", "a"):
            se = _se(par.get(p))
            if se is None:
                continue
            ref, unit = (1.0, "") if p == "a" else (abs(c), " px")
            if not se <= MAX_RELATIVE_SE * ref:
                v = float(par[p]["value"])
                out.append(
                    f"{name}: {p} = {v:.4g} +- {se:.3g}{unit}: the standard error is "
                    f"{100 * se / ref:.0f}% of {'it' if p in ('c', 'a') else 'c'} "
                    f"(at most {100 * MAX_RELATIVE_SE:.0f}%)"
                )
    wl = dict(report.get("wand_length") or {})
    scr = ((report.get("wand_points") or {}).get("screened") or {}).get("sd_percent")
    if scr is not None and (wl.get("sd_percent") is None or scr > wl["sd_percent"]):
        wl["sd_percent"] = scr  # every usable frame, not only the adjusted ones
    if wl.get("sd_percent") is not None and wl["sd_percent"] > MAX_WAND_SD:
        out.append(
            f"the wand's length, triangulated frame by frame, varies by "
            f"{wl['sd_percent']:.0f}% (SD; at most {MAX_WAND_SD:.0f}%): wrong "
            f"--wand-length ({wl.get('given_mm', 0):.4g} mm given, "
            f"{wl.get('mean_mm') or float('nan'):.4g} mm found), wrong --units, or "
            "the wand's ends mixed up"
        )
    validation = report.get("validation") or {}
    e3, ex = validation.get("rms_3d_error_mm"), validation.get("expected_3d_error_mm")
    if e3 is not None and ex is not None and ex > 0 and e3 > MAX_3D_OVER_EXPECTED * ex:
        out.append(
            f"the control points' 3D error ({e3:.3g} mm RMS) is {e3 / ex:.0f} times what "
            f"their RPE implies ({ex:.3g} mm): the cameras fit the images but not the "
            "object (wrong matches, or a wrong unit)"
        )
    return out
