"""The batch spec: a TOML file listing recordings and what to do with each (docs/batch.md).

    [defaults]
    wing = "locust_hindwing"          # or a path, as analyze --wing
    steps = ["track", "analyze"]      # any of: track, analyze, monte-carlo, export-points, meshes
    monte_carlo = 20
    track = { reference = "100:150", guide = "tip" }   # or predictive = true, frames = "0:1000"

    [[recording]]
    project = "2026-06-01/trial01.wdproj"     # relative to the spec's folder
    name = "trial01"                          # optional; default: the project's stem
    track = { reference = "200:250", guide = "tip" }   # overrides defaults

`load_spec` reads and checks the whole spec before any work: every problem of every
recording (an unknown key, a missing project, a bad range, a missing wing file) is one line
of the `SpecError` it raises (`SpecError.problems`). What it returns, `Recording` by
`Recording`, is what the runner (`wingdigitizer.batch.runner`) runs.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from wingdigitizer.errors import InputError

__all__ = ["STEPS", "SpecError", "Recording", "BatchSpec", "load_spec", "parse_spec", "file_sha256"]

#: The steps a recording can run, in the order they run (whatever order the spec lists).
STEPS = ("track", "analyze", "monte-carlo", "meshes", "export-points")

#: Keys of [defaults] and of each [[recording]] (``project`` and ``name``: recordings only).
SETTING_KEYS = (
    "wing",
    "template",
    "steps",
    "monte_carlo",
    "seed",
    "track",
    "analyze",
    "mesh_format",
    "origin",
)
RECORDING_KEYS = ("project", "name", *SETTING_KEYS)
TRACK_KEYS = (
    "reference",
    "guide",
    "predictive",
    "frames",
    "points",
    "backward",
    "max_failures",
    "search",
    "template",
    "method",
    "rpe",
    "overwrite",
)
ANALYZE_KEYS = ("cutoff", "cutoff_mode", "max_gap", "analytic")
#: track keys of one mode, dropped from [defaults] when a recording picks the other mode.
_REFERENCE_ONLY = ("reference", "guide")
_PREDICTIVE_ONLY = ("predictive", "backward", "max_failures")
_NAME_OK = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._+-]*$")
_RANGE = re.compile(r"^\s*(-?\d+)?\s*:\s*(-?\d+)?\s*$")


class SpecError(InputError):
    """A spec with problems: ``problems`` holds one line for each."""

    def __init__(self, problems: list[str]) -> None:
        self.problems = list(problems)
        super().__init__(
            f"{len(self.problems)} problem(s) in the batch spec: " + "; ".join(self.problems)
        )


@dataclass(frozen=True)
class Recording:
    """One recording of a batch: its project, output name, steps and settings.

    ``wing`` and ``template`` are resolved file paths (None where not given); ``track`` and
    ``analyze`` the merged option tables; ``settings()`` the JSON-ready record of all of it
    that the manifest keeps. ``n_frames`` is the project's frame count from its header (None
    if unreadable): the runner hands the longest recordings out first.
    """

    name: str
    project: Path
    steps: tuple[str, ...]
    wing: Path | None = None
    template: Path | None = None
    monte_carlo: int = 0
    seed: int = 0
    track: dict = field(default_factory=dict)
    analyze: dict = field(default_factory=dict)
    mesh_format: str = "vtk"
    origin: str = "upper-left"
    n_frames: int | None = None

    def settings(self) -> dict:
        """Everything but the input files' contents that decides the outputs (JSON-ready)."""
        return {
            "steps": list(self.steps),
            "wing": None if self.wing is None else str(self.wing),
            "template": None if self.template is None else str(self.template),
            "monte_carlo": self.monte_carlo if "monte-carlo" in self.steps else 0,
            "seed": self.seed,
            "track": self.track if "track" in self.steps else {},
            "analyze": self.analyze,
            "mesh_format": self.mesh_format,
            "origin": self.origin,
        }

    def input_files(self) -> dict[str, Path]:
        """The input files whose contents the manifest hashes."""
        files = {"project": self.project}
        if self.wing is not None:
            files["wing"] = self.wing
        if self.template is not None:
            files["template"] = self.template
        return files


@dataclass(frozen=True)
class BatchSpec:
    path: Path | None
    recordings: tuple[Recording, ...]

    def select(self, only) -> tuple[Recording, ...]:
        """The recordings named in ``only`` (names; None: all). Unknown names: `InputError`."""
        if not only:
            return self.recordings
        names = {r.name for r in self.recordings}
        unknown = [n for n in only if n not in names]
        if unknown:
            raise InputError(
                f"--only: no recording named {', '.join(unknown)} in the spec "
                f"(it has {', '.join(sorted(names))})"
            )
        return tuple(r for r in self.recordings if r.name in set(only))


def file_sha256(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def load_spec(path: str | os.PathLike) -> BatchSpec:
    """Read and check a spec file (see the module docstring); relative paths in it are
    relative to its folder. Raises `SpecError` listing every problem, or `InputError` if the
    file cannot be read or is not TOML."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError("batch spec not found", path=path) from None
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"cannot read the batch spec ({e})", path=path) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise InputError(f"not valid TOML ({e})", path=path) from None
    return parse_spec(data, path.absolute().parent, path=path)


def parse_spec(data: dict, folder: str | os.PathLike, *, path=None) -> BatchSpec:
    """Check a spec already parsed from TOML (``folder``: where relative paths start)."""
    folder = Path(folder)
    problems: list[str] = []
    where = f"{path}: " if path else ""
    for k in data:
        if k not in ("defaults", "recording"):
            problems.append(
                f"{where}unknown table or key {k!r} (the spec has [defaults] and "
                "[[recording]] tables)"
            )
    defaults = data.get("defaults", {})
    if not isinstance(defaults, dict):
        problems.append(f"{where}[defaults] must be a table")
        defaults = {}
    for k in defaults:
        if k not in SETTING_KEYS:
            hint = " (only in a [[recording]])" if k in ("project", "name") else ""
            problems.append(
                f"{where}[defaults]: unknown key {k!r}{hint or _did_you_mean([k], SETTING_KEYS)}; "
                f"known: {', '.join(SETTING_KEYS)}"
            )
    # The [defaults] track and analyze tables are checked once, here: a typo in them is one
    # line naming the spec and the key, whether or not any recording runs the step (with
    # the track step, each recording checks the merged table against its own project).
    defaults = dict(defaults)
    for key, check in (("track", _track_form), ("analyze", _analyze_form)):
        if key in defaults:
            table = _table(defaults[key], f"{where}[defaults] {key}", problems)
            defaults[key] = table
            check(table, f"{where}[defaults] {key}", None, problems)
    recs = data.get("recording", [])
    if not isinstance(recs, list) or not recs:
        problems.append(f"{where}no [[recording]] tables: nothing to do")
        recs = []
    out: list[Recording] = []
    names: dict[str, int] = {}
    wings: dict = {}  # wing file -> its definition or the problem reading it (read once)
    for i, rec in enumerate(recs, 1):
        label = f"{where}recording {i}"
        if not isinstance(rec, dict):
            problems.append(f"{label}: must be a table")
            continue
        r = _recording(rec, defaults, folder, label, problems, wings, f"{where}[defaults]")
        if r is None:
            continue
        if r.name in names:
            problems.append(
                f"{label} ({r.name}): the name {r.name!r} is also recording "
                f"{names[r.name]}'s; give each a distinct name"
            )
        names.setdefault(r.name, i)
        out.append(r)
    if problems:
        # A problem of a [defaults] value is the same line for every recording that takes
        # it: said once.
        raise SpecError(list(dict.fromkeys(problems)))
    return BatchSpec(None if path is None else Path(path), tuple(out))


def _did_you_mean(bad, known) -> str:
    """`` (did you mean 'x'?)`` for the first of ``bad`` close to one of ``known`` (a typo:
    ``montecarlo``, ``refrence``, ``monte carlo``), else ""."""
    import difflib

    canon = {re.sub(r"[^a-z0-9]", "", k.lower()): k for k in known}
    for b in bad:
        if not isinstance(b, str):
            continue
        same = canon.get(re.sub(r"[^a-z0-9]", "", b.lower()))
        near = [same] if same else difflib.get_close_matches(b, list(known), n=1, cutoff=0.75)
        if near:
            return f" (did you mean {near[0]!r}?)"
    return ""


def _merged_track(defaults: dict, own: dict) -> dict:
    base = dict(defaults)
    if "predictive" in own and own.get("predictive"):
        for k in _REFERENCE_ONLY:
            base.pop(k, None)
    if "reference" in own:
        for k in _PREDICTIVE_ONLY:
            base.pop(k, None)
    base.update(own)
    return base


def _recording(
    rec: dict,
    defaults: dict,
    folder: Path,
    label: str,
    problems: list[str],
    wings: dict,
    dlabel: str = "[defaults]",
) -> Recording | None:
    """One recording's `Recording` (None without a project), its problems appended. A
    problem of a value it takes from [defaults] is labelled ``dlabel`` (the same line for
    every recording: `parse_spec` says it once); one of its own values, or of its project,
    its own ``label``."""
    n0 = len(problems)
    for k in rec:
        if k not in RECORDING_KEYS:
            problems.append(
                f"{label}: unknown key {k!r}{_did_you_mean([k], RECORDING_KEYS)}; "
                f"known: {', '.join(RECORDING_KEYS)}"
            )
    proj = rec.get("project")
    if not isinstance(proj, str) or not proj.strip():
        problems.append(f'{label}: needs project = "PATH.wdproj" (relative to the spec\'s folder)')
        proj = None  # the rest of the recording is still checked (every problem at once)
    project = Path(os.path.normpath(folder / proj)) if proj else folder
    name = rec.get("name", project.stem)
    if (proj or "name" in rec) and (not isinstance(name, str) or not _NAME_OK.match(name)):
        problems.append(
            f"{label}: name {name!r} must be letters, digits, '.', '_', '+' or '-' "
            "(it names the output folder)"
        )
        name = project.stem
    label = f"{label} ({name})" if proj or "name" in rec else label
    if proj is None:
        pass
    elif not project.is_file():
        problems.append(
            f"{label}: project not found: {project}"
            if not project.exists()
            else f"{label}: project is not a file: {project}"
        )

    def get(key, default=None):
        return rec.get(key, defaults.get(key, default))

    def lab(*keys: str) -> str:
        """Where a problem of these keys' values goes: the recording's, if it sets any."""
        return label if any(k in rec for k in keys) else dlabel

    steps = get("steps", ["analyze"])
    if isinstance(steps, str):
        steps = [steps]
    if not isinstance(steps, list) or not steps or not all(isinstance(s, str) for s in steps):
        problems.append(f"{lab('steps')}: steps must be a list of step names ({', '.join(STEPS)})")
        steps = []
    bad = [s for s in steps if s not in STEPS]
    if bad:
        problems.append(
            f"{lab('steps')}: unknown step(s) {', '.join(map(repr, bad))}"
            f"{_did_you_mean(bad, STEPS)}; steps are {', '.join(STEPS)}"
        )
    steps = tuple(s for s in STEPS if s in steps)
    analyses = "analyze" in steps or "monte-carlo" in steps
    if "monte-carlo" in steps and "analyze" not in steps:
        steps = tuple(s for s in STEPS if s in (*steps, "analyze"))  # Monte Carlo analyses
    if "meshes" in steps and not analyses:
        problems.append(
            f"{lab('steps')}: the meshes step needs analyze (meshes come from the analysis)"
        )

    mc = get("monte_carlo", 20 if "monte-carlo" in steps else 0)
    if isinstance(mc, bool) or not isinstance(mc, int) or mc < 0 or mc == 1:
        problems.append(
            f"{lab('monte_carlo')}: monte_carlo must be a whole number of draws >= 2 (or 0), "
            f"got {mc!r}"
        )
        mc = -1  # reported
    if "monte-carlo" in steps and mc == 0:
        problems.append(
            f"{lab('steps', 'monte_carlo')}: the monte-carlo step needs monte_carlo = N draws "
            "(N >= 2)"
        )
    mc = max(mc, 0)
    seed = get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        problems.append(f"{lab('seed')}: seed must be a whole number >= 0, got {seed!r}")
        seed = 0

    wing = template = None
    w = get("wing")
    if analyses and w is None:
        problems.append(
            f'{lab("steps", "wing")}: analyze needs wing = "NAME or PATH" (as analyze --wing)'
        )
    elif w is not None:
        wing = _resolve_file(w, folder, "wings", f"{lab('wing')}: wing", problems)
    t = get("template")
    if t is not None:
        template = _resolve_file(t, folder, "templates", f"{lab('template')}: template", problems)

    n_frames, point_names = _header(project) if proj and project.is_file() else (None, None)
    if wing is not None and analyses and point_names is not None:
        _check_wing_points(wing, point_names, project, label, problems, wings, lab("wing"))
    if template is not None and analyses:
        _check_template_points(
            template, point_names, project, label, problems, wings, lab("template")
        )
    own_track = _table(rec.get("track", {}), f"{label}: track", problems)
    track = _merged_track(defaults.get("track", {}), own_track)
    inherited = frozenset(k for k in track if k not in own_track)  # checked in [defaults]
    # the table as a whole: the recording's if it has a track table, else the default's
    whole = f"{label}: track" if own_track else f"{dlabel} track"
    if "track" in steps:
        _check_track(track, f"{label}: track", n_frames, problems, inherited, whole)
    elif rec.get("track"):
        problems.append(f'{label}: a track table but no track step (add "track" to steps)')
        # and what adding the step would report next, now (every problem at once)
        _check_track(track, f"{label}: track", n_frames, problems, inherited, whole)
    own_analyze = _table(rec.get("analyze", {}), f"{label}: analyze", problems)
    analyze = {**defaults.get("analyze", {}), **own_analyze}
    _analyze_form(own_analyze, f"{label}: analyze", None, problems)
    mesh_format = get("mesh_format", "vtk")
    if mesh_format not in ("vtk", "ply", "obj"):
        problems.append(
            f"{lab('mesh_format')}: mesh_format must be vtk, ply or obj, got {mesh_format!r}"
        )
    origin = get("origin", "upper-left")
    if origin not in ("upper-left", "lower-left"):
        problems.append(f"{lab('origin')}: origin must be upper-left or lower-left, got {origin!r}")
    if proj is None:
        return None
    if len(problems) > n0:
        return Recording(name, project, steps)  # for the name check only; never run
    return Recording(
        name,
        project,
        steps,
        wing,
        template,
        mc,
        seed,
        track,
        analyze,
        mesh_format,
        origin,
        n_frames=n_frames,
    )


def _table(value, label: str, problems: list[str]) -> dict:
    if not isinstance(value, dict):
        problems.append(f'{label} must be a table, e.g. {{ reference = "100:150", guide = "tip" }}')
        return {}
    return dict(value)


def _resolve_file(value, folder: Path, shipped: str, label: str, problems: list[str]):
    from wingdigitizer._resources import shipped_names, shipped_or_path

    if not isinstance(value, str) or not value.strip():
        problems.append(f"{label} must be a file name or path")
        return None
    p = folder / value
    if p.is_file():
        return Path(os.path.normpath(p))
    s = shipped_or_path(value, shipped)
    if s.is_file():
        return s.absolute()
    names = shipped_names(shipped)
    near = _did_you_mean([value], names).strip(" ()")
    problems.append(
        f"{label} not found: {p} ({near + ' ' if near else ''}shipped, usable by name: "
        f"{', '.join(names) or 'none'})"
    )
    return None


def _header(project: Path) -> tuple[int | None, tuple[str, ...] | None]:
    """The project's frame count and point names from its header (``/meta`` n_frames and
    ``/points/names``, the layout of `wingdigitizer.io.project`: two small reads, no
    observations), each None if it cannot be read: the run then fails on it with the
    reader's own message."""
    n_frames = names = None
    try:
        import h5py

        with h5py.File(project, "r") as h:
            try:
                n_frames = int(h["meta"].attrs["n_frames"])
            except Exception:  # a damaged header: reported when its recording runs
                pass
            try:
                ds = h["points"]["names"]
                if isinstance(ds, h5py.Dataset) and ds.dtype.kind in "OSU" and ds.ndim == 1:
                    names = tuple(str(x) for x in ds.asstr()[()])
            except Exception:
                pass
    except Exception:  # not HDF5 (a damaged file): reported when its recording runs
        pass
    return n_frames, names


def _read_once(read: dict, key, path: Path, load):
    """``load(path)``, or the one-line problem reading it, each file read once per check
    (``read``: what was read, by ``key``)."""
    if key not in read:
        try:
            read[key] = load(path)
        except InputError as e:
            read[key] = str(e)
    return read[key]


def _missing(names, have: set) -> tuple[list[str], str]:
    """The ``names`` not in ``have``, and the first five of them as a problem line shows them."""
    missing = [n for n in names if n not in have]
    return missing, ", ".join(map(repr, missing[:5])) + (" ..." if len(missing) > 5 else "")


def _check_wing_points(
    wing: Path,
    point_names,
    project: Path,
    label: str,
    problems: list[str],
    wings: dict,
    file_label: str | None = None,
) -> None:
    """A problem line if the wing names points the project lacks: the analyze step would
    fail on it (`WingDefinition.check_points`), after any tracking before it. One that
    cannot be read is reported under ``file_label`` (default ``label``)."""
    from wingdigitizer.analysis.wingdef import load_wing_definition

    w = _read_once(wings, wing, wing, load_wing_definition)
    if isinstance(w, str):
        problems.append(f"{file_label or label}: wing: {w}")
        return
    have = set(point_names)
    missing, shown = _missing(w.all_points, have)
    if missing:
        problems.append(
            f"{label}: wing {w.name!r} ({wing}) names {len(missing)} of its "
            f"{len(w.all_points)} point(s) that the project {project} does not have "
            f"(it has {len(have)}): {shown}"
        )


def _check_template_points(
    template: Path,
    point_names,
    project: Path | None,
    label: str,
    problems: list[str],
    read: dict,
    file_label: str | None = None,
) -> None:
    """A problem line if the wing template cannot be read, or (``point_names`` known) names
    features the project lacks: the analyze step would fail on it (`template_columns`),
    after any tracking before it. ``read``: files already read, by path (each read once)."""
    from wingdigitizer.analysis.template import load_template

    t = _read_once(read, ("template", template), template, load_template)
    if isinstance(t, str):
        problems.append(f"{file_label or label}: template: {t}")
        return
    if point_names is None:
        return
    have = set(point_names)
    missing, shown = _missing(t.feature_names, have)
    if missing:
        problems.append(
            f"{label}: template ({template}) names {len(missing)} of its "
            f"{len(t.feature_names)} feature(s) that the project {project} does not have "
            f"(it has {len(have)} points): {shown}"
        )


def _range(text, n_frames: int | None, label: str, problems: list[str]) -> None:
    if not isinstance(text, str):
        problems.append(f'{label} must be text "A:B" (frames A to B-1), got {text!r}')
        return
    m = _RANGE.match(text)
    if not m:
        problems.append(f'{label} {text!r}: use "A:B" (frames A to B-1, 0-based)')
        return
    if n_frames is None:
        return
    from wingdigitizer.tracking.common import parse_frame_range

    try:
        parse_frame_range(text, n_frames, label)
    except InputError as e:
        problems.append(str(e))


def _track_form(t: dict, label: str, n_frames: int | None, problems: list[str]) -> None:
    """Each key of a track table on its own: known, of the right kind, its ranges "A:B"
    (and within ``n_frames`` when known)."""
    for k in t:
        if k not in TRACK_KEYS:
            problems.append(
                f"{label}: unknown key {k!r}{_did_you_mean([k], TRACK_KEYS)}; "
                f"known: {', '.join(TRACK_KEYS)}"
            )
    if "predictive" in t and not isinstance(t["predictive"], bool):
        problems.append(f"{label}: predictive must be true or false")
    if t.get("reference") is not None:
        _range(t["reference"], n_frames, f"{label}: reference", problems)
    if "frames" in t:
        _range(t["frames"], n_frames, f"{label}: frames", problems)
    pts = t.get("points")
    if pts is not None and not (
        isinstance(pts, str) or (isinstance(pts, list) and all(isinstance(p, str) for p in pts))
    ):
        problems.append(f"{label}: points must be a list of names or comma-separated text")
    for k, kind, lo in (
        ("search", (int, float), 1),
        ("template", int, 3),
        ("max_failures", int, 1),
        ("rpe", (int, float), 0),
    ):
        if k in t and (isinstance(t[k], bool) or not isinstance(t[k], kind) or not t[k] >= lo):
            problems.append(f"{label}: {k} must be a number >= {lo}, got {t[k]!r}")
    if "template" in t and isinstance(t["template"], int) and t["template"] % 2 == 0:
        problems.append(f"{label}: template must be an odd size in px, got {t['template']}")
    if "method" in t and t["method"] not in ("ssd", "ncc"):
        problems.append(f"{label}: method must be ssd or ncc, got {t['method']!r}")
    for k in ("backward", "overwrite"):
        if k in t and not isinstance(t[k], bool):
            problems.append(f"{label}: {k} must be true or false")


def _check_track(
    t: dict,
    label: str,
    n_frames: int | None,
    problems: list[str],
    inherited=frozenset(),
    whole: str | None = None,
) -> None:
    """A recording's merged track table. ``inherited``: its keys from [defaults] track,
    whose form `parse_spec` checked once; here only their ranges against this project's
    frames, and what the table as a whole needs (a mode, a guide), under ``whole`` (default
    ``label``: the default table's label where the recording has no track table)."""
    whole = whole or label
    _track_form({k: v for k, v in t.items() if k not in inherited}, label, n_frames, problems)
    for k in ("reference", "frames"):
        v = t.get(k)
        if k in inherited and n_frames is not None and isinstance(v, str) and _RANGE.match(v):
            _range(v, n_frames, f"{label}: {k} (from [defaults])", problems)
    ref, pred = t.get("reference"), t.get("predictive", False)
    if bool(ref) == bool(pred):
        problems.append(
            f'{whole}: give reference = "A:B" with guide = "NAME", or predictive = true'
        )
    if ref is not None:
        if not isinstance(t.get("guide"), str):
            problems.append(
                f'{whole}: reference needs guide = "NAME" (the point digitized '
                "in every frame, e.g. the wing tip)"
            )
    elif "guide" in t:
        problems.append(f"{whole}: guide is for reference tracking")


def _analyze_form(a: dict, label: str, _n_frames, problems: list[str]) -> None:
    """An analyze table's keys on their own (`_track_form`'s signature)."""
    _check_analyze(a, label, problems)


def _check_analyze(a: dict, label: str, problems: list[str]) -> None:
    for k in a:
        if k not in ANALYZE_KEYS:
            problems.append(
                f"{label}: unknown key {k!r}{_did_you_mean([k], ANALYZE_KEYS)}; "
                f"known: {', '.join(ANALYZE_KEYS)}"
            )
    c = a.get("cutoff", "auto")
    if not (c == "auto" or (isinstance(c, int | float) and not isinstance(c, bool) and c > 0)):
        problems.append(f'{label}: cutoff must be "auto" or a frequency in Hz > 0, got {c!r}')
    if a.get("cutoff_mode", "wing") not in ("point", "axis", "wing"):
        problems.append(f"{label}: cutoff_mode must be point, axis or wing")
    g = a.get("max_gap", 3)
    if isinstance(g, bool) or not isinstance(g, int) or g < 0:
        problems.append(f"{label}: max_gap must be a whole number of frames >= 0, got {g!r}")
    if "analytic" in a and not isinstance(a["analytic"], bool):
        problems.append(f"{label}: analytic must be true or false")


def settings_json(rec: Recording) -> str:
    return json.dumps(rec.settings(), sort_keys=True)


# ------------------------------------------------------------------ writing a spec
def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a TOML basic string is a JSON string for these characters
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {type(v).__name__} to a spec")


def spec_text(projects, *, folder, defaults: dict | None = None, names: dict | None = None) -> str:
    """A spec (TOML text) for ``projects`` (paths), relative to ``folder`` where they are
    below it, with ``defaults`` as its [defaults] table (keys as in `SETTING_KEYS`) and
    optional ``names`` {project path: name}. What File > Batch... writes; `load_spec` reads
    it back."""
    folder = Path(folder).absolute()
    lines = ["# wingdigitizer batch spec (docs/batch.md)", "[defaults]"]
    for k, v in (defaults or {}).items():
        if v is not None and v != {}:
            lines.append(f"{k} = {_toml_value(v)}")
    taken: set[str] = set()
    for p in projects:
        p = Path(p).absolute()
        try:
            rel = p.relative_to(folder).as_posix()
        except ValueError:
            rel = str(p)
        lines += ["", "[[recording]]", f"project = {_toml_value(rel)}"]
        name = (names or {}).get(str(p)) or (names or {}).get(p)
        stem = re.sub(r"[^A-Za-z0-9._+-]", "_", p.stem) or "recording"
        if not _NAME_OK.match(stem):
            stem = "r" + stem
        if name is None and (stem in taken or stem != p.stem):
            k, name = 2, f"{stem}-2" if stem in taken else stem
            while name in taken:
                k += 1
                name = f"{stem}-{k}"
        if name is not None:
            lines.append(f"name = {_toml_value(name)}")
        taken.add(name or stem)
    return "\n".join(lines) + "\n"
