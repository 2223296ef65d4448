"""`wingdigitizer export-calibration` / `import-calibration`: other tools' calibration files.

    wingdigitizer export-calibration calib.json -o calibration.toml [--units m]
    wingdigitizer export-calibration calib.json -o cams.yml          # OpenCV, one file a camera
    wingdigitizer import-calibration calibration.toml -o calib.json [--units m]
    wingdigitizer import-calibration left.yml right.yml -o calib.json [--image-size WxH ...]

The format follows the file name: ``.toml`` is anipose/caliscope, ``.yml``,
``.yaml`` and ``.xml`` are OpenCV FileStorage camera files. Bad input is one
line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from wingdigitizer.cli import options
from wingdigitizer.errors import InputError

__all__ = ["add_parsers"]

_OPENCV = (".yml", ".yaml", ".xml")


def add_parsers(subparsers) -> None:
    """Register ``export-calibration`` and ``import-calibration``."""
    p = subparsers.add_parser(
        "export-calibration",
        help="write a calibration as anipose/caliscope calibration.toml or OpenCV YAML/XML",
        description="Write a wingdigitizer calibration for another tool: an anipose/caliscope "
        "calibration.toml (.toml; lengths in metres by default) or OpenCV camera files (.yml, "
        ".yaml, .xml; one file per camera, named OUT_<camera> when there are several).",
    )
    p.add_argument("calibration", metavar="CALIB.json", help="the wingdigitizer calibration")
    options.add_output(
        p,
        metavar="OUT.toml|OUT.yml|OUT.xml",
        help="the file to write; its ending chooses the format",
    )
    options.add_units(
        p,
        choices=("m", "mm", "cm"),
        default=None,
        help="length unit in the output (default: m for .toml, mm for OpenCV)",
    )
    p.set_defaults(func=_export)
    q = subparsers.add_parser(
        "import-calibration",
        help="read an anipose/caliscope calibration.toml or OpenCV YAML/XML camera files",
        description="Read another tool's calibration into a wingdigitizer calibration file "
        "(mm): one anipose/caliscope calibration.toml, or one OpenCV camera file per camera.",
    )
    q.add_argument(
        "inputs",
        nargs="+",
        metavar="FILE",
        help="an anipose/caliscope calibration.toml, or OpenCV camera files",
    )
    options.add_output(q, metavar="CALIB.json", help="the calibration file to write")
    options.add_units(
        q,
        choices=("m", "mm", "cm"),
        default=None,
        help="length unit of the input (default: m for .toml, mm for OpenCV files, "
        "unless the file says)",
    )
    options.add_image_size(q, help="OpenCV files without image_width/height: once per file")
    q.set_defaults(func=_import)


def _export(args: argparse.Namespace) -> int:
    from wingdigitizer.io import interchange
    from wingdigitizer.io.atomic import check_writable
    from wingdigitizer.io.calibration import load_calibration

    options.check_output(args.output, "calibration", inputs=[args.calibration], force=args.force)
    rig = load_calibration(args.calibration)
    out = Path(args.output)
    suffix = out.suffix.lower()
    targets = (
        [out]
        if suffix == ".toml"
        else interchange.opencv_camera_paths(rig, out)
        if suffix in _OPENCV
        else []
    )
    for t in targets:
        check_writable(t, what="calibration export", kind="text", force=args.force)
    if suffix == ".toml":
        units = args.units or "m"
        interchange.write_anipose_toml(rig, out, units=units)
        print(f"wrote {out} (anipose/caliscope, {rig.n_cameras} cameras, lengths in {units})")
    elif suffix in _OPENCV:
        units = args.units or "mm"
        if rig.n_cameras > 1:
            print(
                f"OpenCV camera files hold one camera each: {rig.n_cameras} files written "
                f"beside {out.name}, named {out.stem}_<camera>{out.suffix} ({out.name} itself "
                "is not written)"
            )
        for cam, path in zip(rig.cameras, interchange.opencv_camera_paths(rig, out), strict=True):
            interchange.write_opencv_camera(cam, path, units=units)
            print(f"wrote {path} (OpenCV camera {cam.name}, lengths in {units})")
    else:
        raise InputError(
            "the output must end in .toml (anipose/caliscope) or .yml, .yaml, .xml (OpenCV)",
            path=out,
        )
    return 0


def _import(args: argparse.Namespace) -> int:
    from wingdigitizer.io import interchange
    from wingdigitizer.io.calibration import save_calibration

    options.check_output(
        args.output, "calibration file", inputs=args.inputs, force=args.force, kind="calibration"
    )
    paths = [Path(p) for p in args.inputs]
    kinds = {
        ".toml"
        if p.suffix.lower() == ".toml"
        else "opencv"
        if p.suffix.lower() in _OPENCV
        else p.suffix
        for p in paths
    }
    if kinds == {".toml"}:
        if len(paths) != 1:
            raise InputError("give one calibration.toml (it holds every camera)")
        units = args.units or "m"
        skipped: list[str] = []
        rig = interchange.read_anipose_toml(paths[0], units=units, skipped=skipped)
        for line in skipped:
            print(f"left out {line}", file=sys.stderr)
        source = {
            "source": "anipose/caliscope import",
            "file": str(paths[0]),
            "units": units,
            "left_out": skipped,
        }
    elif kinds == {"opencv"}:
        sizes = options.image_size_list(args.image_size)
        if sizes is not None and len(sizes) != len(paths):
            raise InputError(f"{len(sizes)} --image-size for {len(paths)} files; give one per file")
        units = args.units or "mm"
        rig = interchange.read_opencv_cameras(paths, image_sizes=sizes, units=units)
        source = {"source": "OpenCV import", "files": [str(p) for p in paths], "units": units}
    else:
        raise InputError(
            "give one .toml (anipose/caliscope) or OpenCV .yml/.yaml/.xml files, "
            f"not {', '.join(sorted(str(k) for k in kinds))}"
        )
    save_calibration(rig, args.output, report=source)
    for cam in rig.cameras:
        print(
            f"  {cam.name}: {cam.width}x{cam.height} px, c = {cam.principal_distance:.2f} px, "
            f"{cam.lens_model} lens, X_O = "
            f"{[round(float(v), 3) for v in cam.perspective_centre]} mm"
        )
    print(f"wrote {args.output}")
    return 0
