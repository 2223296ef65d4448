"""Benchmark: the independent acceptance check of issue #3, full matrix.

Run:  python tests/benchmarks/bench_calibration_acceptance.py [--instants 16] [--seeds 1]

For both of the paper's rigs (locust: 22x22 dots of 1 mm at 2 mm pitch; hoverfly: 18x18 of
0.75 mm at 1.5 mm) and for pinhole, Brown-distorted and radially distorted lenses, it renders
grid images with its own renderer (tests/test_calibration_acceptance.py), runs the real
``wingdigitizer calibrate`` command as a subprocess and scores the calibrated rig against the
oracle that knows the true cameras: RMS 3D error of fresh noisy (0.3 px) observations
triangulated with the calibrated rig over that with the true rig (goal <= 1.03), and the
scale error (goal |s - 1| <= 50 ppm). Prints a table and writes it to
docs/performance-calibration-acceptance.md. Every RNG is seeded.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "tests"))

import test_calibration_acceptance as acc  # noqa: E402

#: (rig, true lens, --distortion); pinhole rigs are calibrated with the paper's model.
MATRIX = [
    ("locust", "pinhole", "none"),
    ("locust", "brown", "brown"),
    ("locust", "radial", "radial"),
    ("hoverfly", "pinhole", "none"),
    ("hoverfly", "brown", "brown"),
    ("hoverfly", "radial", "radial"),
]

#: Informative probes beyond the acceptance matrix (``--probes``): (label, rig, lens, model,
#: instants, image-model overrides, expected to pass).
PROBES = [
    (
        "harsh images: noise 8 grey levels, contrast 120, blur 1.0 px",
        "locust",
        "brown",
        "brown",
        16,
        {"NOISE_GREY": 8.0, "BRIGHT": 200.0, "DARK": 80.0, "BLUR_SIGMA_PX": 1.0},
        True,
    ),
    ("few instants: 6 (none held out)", "hoverfly", "brown", "brown", 6, {}, True),
    (
        "wrong model: distorted lenses calibrated as pinhole (must fail)",
        "locust",
        "brown",
        "none",
        16,
        {},
        False,
    ),
]


class _ImageModel:
    """Temporarily override the renderer's image-model constants."""

    def __init__(self, **kw):
        self.kw, self.old = kw, {}

    def __enter__(self):
        for k, v in self.kw.items():
            self.old[k] = getattr(acc, k)
            setattr(acc, k, v)

    def __exit__(self, *exc):
        for k, v in self.old.items():
            setattr(acc, k, v)


def _fmt_row(r: acc.CaseResult, seed: int) -> dict:
    s = r.score
    rep = r.report or {}
    val = rep.get("validation") or {}
    rpe = ((rep.get("rpe") or {}).get("all") or {}).get("rms")
    ok = (
        s is not None
        and s.error_ratio <= acc.MAX_ERROR_RATIO
        and abs(s.scale_ppm) <= acc.MAX_SCALE_PPM
    )
    return {
        "rig": r.rig_name,
        "lens": r.lens,
        "model": r.distortion,
        "seed": seed,
        "instants": r.n_instants,
        "back": r.n_back,
        "tilt": r.max_tilt_deg,
        "obl": r.max_obliquity_deg,
        "ratio": None if s is None else s.error_ratio,
        "rms_cal": None if s is None else 1e3 * s.rms_calibrated_mm,
        "rms_or": None if s is None else 1e3 * s.rms_oracle_mm,
        "sys": None if s is None else 1e3 * s.systematic_mm,
        "scale": None if s is None else s.scale_ppm,
        "base": None if s is None else s.baseline_ppm,
        "rep_scale": val.get("scale_error_ppm"),
        "rpe": rpe,
        "t_cal": r.calibrate_s,
        "t_render": r.render_s,
        "rc": r.returncode,
        "pass": bool(ok),
    }


COLUMNS = [
    ("rig", "rig", "{}"),
    ("lens", "true lens", "{}"),
    ("model", "--distortion", "{}"),
    ("seed", "seed", "{}"),
    ("instants", "instants", "{}"),
    ("back", "seen from back", "{}"),
    ("tilt", "max tilt deg", "{:.0f}"),
    ("obl", "max obliquity deg", "{:.0f}"),
    ("ratio", "3D error ratio", "{:.5f}"),
    ("rms_cal", "RMS 3D calibrated um", "{:.2f}"),
    ("rms_or", "RMS 3D oracle um", "{:.2f}"),
    ("sys", "systematic um", "{:.3f}"),
    ("scale", "scale ppm", "{:+.2f}"),
    ("base", "baselines ppm", "{:+.1f}"),
    ("rep_scale", "report held-out scale ppm", "{:+.1f}"),
    ("rpe", "report RPE RMS px", "{:.4f}"),
    ("t_cal", "calibrate s", "{:.1f}"),
    ("t_render", "render s", "{:.1f}"),
    ("rc", "exit", "{}"),
    ("pass", "pass", "{}"),
]


def _cell(v, spec):
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "**NO**"
    return spec.format(v)


def table(rows: list[dict], columns=None) -> str:
    columns = COLUMNS if columns is None else columns
    head = "| " + " | ".join(c[1] for c in columns) + " |"
    sep = "|" + "|".join("---" for _ in columns) + "|"
    body = ["| " + " | ".join(_cell(r[k], spec) for k, _, spec in columns) + " |" for r in rows]
    return "\n".join([head, sep, *body])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--instants", type=int, default=16)
    ap.add_argument("--seeds", type=int, default=1, help="seeds per case (0, 1, ...)")
    ap.add_argument("--only", nargs="*", help="cases as rig/lens, e.g. locust/brown")
    ap.add_argument("--out", default=str(REPO / "docs" / "performance-calibration-acceptance.md"))
    ap.add_argument("--keep", metavar="DIR", help="keep images and calibration files here")
    ap.add_argument("--probes", action="store_true", help="also run the informative probes")
    args = ap.parse_args()
    cases = [c for c in MATRIX if not args.only or f"{c[0]}/{c[1]}" in args.only]
    root = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="calib_acceptance_"))
    root.mkdir(parents=True, exist_ok=True)
    rows, probe_rows, failures = [], [], []
    t_all = time.perf_counter()
    try:
        for rig_name, lens, model in cases:
            for k in range(args.seeds):
                seed = 5000 + 100 * MATRIX.index((rig_name, lens, model)) + k
                wd = root / f"{rig_name}-{lens}-{model}-{seed}"
                shutil.rmtree(wd, ignore_errors=True)
                wd.mkdir(parents=True)
                r = acc.run_case(rig_name, lens, model, args.instants, wd, seed)
                row = _fmt_row(r, seed)
                rows.append(row)
                print(
                    " ".join(f"{k_}={_cell(row[k_], spec)}" for k_, _, spec in COLUMNS), flush=True
                )
                if r.returncode != 0:
                    failures.append(
                        f"{rig_name}/{lens} seed {seed}: exit {r.returncode}: "
                        f"{r.stderr.strip().splitlines()[-1] if r.stderr else ''}"
                    )
                elif not row["pass"]:
                    failures.append(
                        f"{rig_name}/{lens} seed {seed}: ratio {row['ratio']:.5f}, "
                        f"scale {row['scale']:+.2f} ppm"
                    )
        if args.probes:
            for j, (label, rig_name, lens, model, n, over, expect) in enumerate(PROBES):
                seed = 7000 + 100 * j
                wd = root / f"probe{j}-{rig_name}-{lens}-{model}-{seed}"
                shutil.rmtree(wd, ignore_errors=True)
                wd.mkdir(parents=True)
                with _ImageModel(**over):
                    r = acc.run_case(rig_name, lens, model, n, wd, seed)
                row = _fmt_row(r, seed)
                row["probe"] = label
                row["expected"] = "pass" if expect else "fail"
                probe_rows.append(row)
                print(
                    label,
                    " ".join(f"{k_}={_cell(row[k_], spec)}" for k_, _, spec in COLUMNS),
                    flush=True,
                )
                if row["pass"] != expect:
                    failures.append(
                        f"probe '{label}': pass={row['pass']}, expected {expect} "
                        f"(ratio {row['ratio']}, scale {row['scale']} ppm, exit "
                        f"{row['rc']})"
                    )
    finally:
        if not args.keep:
            shutil.rmtree(root, ignore_errors=True)
    total = time.perf_counter() - t_all
    tab = table(rows)
    print()
    print(tab)
    probe_tab = ""
    if probe_rows:
        cols = [("probe", "probe", "{}"), ("expected", "expected", "{}")]
        probe_tab = table(probe_rows, cols + COLUMNS)
        print()
        print(probe_tab)
    print(f"\ntotal {total:.0f} s; {'all pass' if not failures else 'FAILURES:'}")
    for f in failures:
        print("  " + f)
    probes_section = ""
    if probe_tab:
        probes_section = (
            "\n**Probes** (`--probes`, informative, beyond the issue's image model; the last "
            "row shows that the check fails a wrong calibration end to end):\n\n" + probe_tab + "\n"
        )
    doc = f"""# Calibration acceptance (issue #3): independent end-to-end check

Generated by `python tests/benchmarks/bench_calibration_acceptance.py --instants {args.instants} --seeds {args.seeds}{" --probes" if args.probes else ""}`
on {_dt.date.today().isoformat()} ({platform.python_implementation()} {platform.python_version()}, {os.cpu_count()} CPUs, {platform.machine()}).
The fast subset runs in CI as `tests/test_calibration_acceptance.py`.

**Method.** For each case the true rig (`wingdigitizer.synthetic.locust_rig` /
`hoverfly_rig`; "brown": `distortion=True`, k1 k2 p1 p2 and off-centre principal points;
"radial": the same with p1 = p2 = 0) sees the paper's grid (locust 22x22 dots of 1 mm at 2 mm
pitch, hoverfly 18x18 of 0.75 mm at 1.5 mm) at {args.instants} random poses in the working
volume: normal within {acc.MAX_TILT_DEG:g} deg of the rig's best-seen normal (either face up), at
most {acc.MAX_OBLIQUITY_DEG:g} deg obliquity in any camera, random spin, the whole grid inside every
image. "seen from back" counts instants where some cameras see the plate through the glass.
Images (8-bit PNG, dark dots on a bright field) come from the test's own renderer: exact
back-projection of pixel samples onto the grid plane through `Camera.normalize`, rim pixels
supersampled {acc.SUPERSAMPLE}x{acc.SUPERSAMPLE}, Gaussian blur sigma {acc.BLUR_SIGMA_PX} px, noise
{acc.NOISE_GREY:g} grey levels. `wingdigitizer calibrate --grid --pitch --dot-diameter
--distortion MODEL cam1 cam2 cam3 cam4 -o calib.json` runs as a subprocess ("calibrate s" is
its wall time; defaults otherwise: a fifth of the instants held out).

**Score.** 4000 fresh points uniform in the working volume, seen by every camera, projected
with the true cameras, {acc.ORACLE_NOISE_PX} px noise, triangulated (`CameraRig.triangulate`)
with the true rig (oracle) and the calibrated rig. The truth is expressed in camera 1's true
frame; a rigid transform (no scale) fitted to noise-free triangulations with the calibrated
rig aligns it. "3D error ratio" = RMS calibrated / RMS oracle (goal <= {acc.MAX_ERROR_RATIO});
"systematic" = RMS distance of the aligned noise-free triangulations from the truth. "scale ppm"
= RMS spread of the noise-free triangulations about their centroid over the true spread, minus 1
(goal within +-{acc.MAX_SCALE_PPM:g} ppm); "baselines ppm" = mean ratio of the 6 camera-centre
distances (informative: centres are far from the volume and less well determined). The
report's own held-out scale and RPE are shown for comparison.

{tab}
{probes_section}
Total {total:.0f} s. {"All cases meet both goals." if not failures else "Failures: " + "; ".join(failures)}
"""
    Path(args.out).write_text(doc, encoding="utf-8")
    print(f"wrote {args.out}")
    return 0 if not failures else 1


if __name__ == "__main__":
    sys.exit(main())
