"""`wingdigitizer info CALIB.json`: a calibration file's cameras, one line each."""

from __future__ import annotations

import argparse
import os

__all__ = ["add_parser", "run"]


def add_parser(subparsers) -> argparse.ArgumentParser:
    i = subparsers.add_parser("info", help="summarize a calibration file")
    i.add_argument("calibration", metavar="CALIB.json", help="a wingdigitizer calibration file")
    i.set_defaults(func=run)
    return i


def run(args: argparse.Namespace) -> int:
    from wingdigitizer.errors import InputError
    from wingdigitizer.io.calibration import load_calibration

    hdf5 = False  # else load_calibration says what is wrong with the path (a FIFO, missing)
    if os.path.isfile(args.calibration):
        try:
            with open(args.calibration, "rb") as f:
                hdf5 = f.read(8) == b"\x89HDF\r\n\x1a\n"
        except OSError:
            pass
    if hdf5:
        raise InputError(
            "an HDF5 file (a .wdproj project or an analysis results.h5): "
            "info summarizes a calibration file (.json)",
            path=args.calibration,
        )
    rig = load_calibration(args.calibration)
    print(f"{args.calibration}: {rig.n_cameras} cameras")
    for cam in rig.cameras:
        lag = cam.time_offset_frames
        print(
            f"  {cam.name}: {cam.width}x{cam.height} px, c = {cam.principal_distance:.2f} px, "
            f"X_O = {[round(float(v), 3) for v in cam.perspective_centre]} mm, "
            f"distortion = {[float(v) for v in cam.distortion]}"
            + (f", time offset {lag:+.3f} frames (+ late)" if lag else "")
        )
    return 0
