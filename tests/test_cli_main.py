"""`wingdigitizer.cli.entry.main`: every failure is one line with the right exit code, the
verbosity options, the log file, and the CLI package's shape (issue 20)."""

from __future__ import annotations

import logging
import subprocess
import sys

import pytest

from wingdigitizer.cli import info, main
from wingdigitizer.cli.entry import COMMAND_MODULES, build_parser, default_log_file
from wingdigitizer.io.calibration import save_calibration
from wingdigitizer.synthetic import locust_rig


def _fail_with(exc):
    def run(args):
        raise exc

    return run


def test_an_internal_error_is_one_line_and_its_traceback_goes_to_the_log(
    tmp_path, monkeypatch, capsys
):
    monkeypatch.setattr(info, "run", _fail_with(ZeroDivisionError("division by zero")))
    log = tmp_path / "run.log"
    assert main(["info", "x.json", "--log-file", str(log)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in err[0]
    assert err[0].startswith("internal error: ZeroDivisionError: division by zero")
    assert err[0].endswith(f"(traceback in {log})")
    text = log.read_text()
    assert "Traceback (most recent call last)" in text and "ZeroDivisionError" in text
    assert "_fail_with" in text or "in run" in text  # the frame that raised


def test_without_log_file_the_traceback_goes_under_the_cache_folder(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("WINGDIGITIZER_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(info, "run", _fail_with(KeyError("k")))
    assert main(["info", "x.json"]) == 1
    where = default_log_file()
    assert where == tmp_path / "cache" / "logs" / "wingdigitizer.log"
    assert f"(traceback in {where})" in capsys.readouterr().err
    assert "KeyError" in where.read_text()


def test_ctrl_c_exits_130_without_a_traceback(monkeypatch, capsys):
    monkeypatch.setattr(info, "run", _fail_with(KeyboardInterrupt()))
    assert main(["info", "x.json"]) == 130
    assert capsys.readouterr().err.strip() == "interrupted"


def test_output_piped_into_a_reader_that_stops_is_quiet(tmp_path):
    """`wingdigitizer info calib.json | head -0`: the reader goes away before the output is
    written; no `error: Broken pipe` and no "Exception ignored" at exit, the code is 141."""
    path = tmp_path / "calib.json"
    save_calibration(locust_rig(), path)
    p = subprocess.Popen(
        [sys.executable, "-m", "wingdigitizer", "info", str(path)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    p.stdout.close()  # before the child has imported anything, let alone printed
    err = p.stderr.read().decode()
    p.stderr.close()
    assert p.wait(timeout=120) == 141, err
    assert err == ""


def test_a_broken_pipe_other_than_stdout_is_an_error_line(monkeypatch, capsys):
    monkeypatch.setattr(info, "run", _fail_with(BrokenPipeError(32, "Broken pipe")))
    assert main(["info", "x.json"]) == 2
    assert capsys.readouterr().err.strip() == "error: Broken pipe"


def test_bad_input_is_still_one_error_line_exit_2(tmp_path, capsys):
    assert main(["info", str(tmp_path / "missing.json")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ")


@pytest.mark.parametrize("where", ["before the command", "after the command"])
def test_verbose_shows_the_librarys_log_records(tmp_path, monkeypatch, capsys, where):
    def run(args):
        logging.getLogger("wingdigitizer.cli.info").info("a step")
        logging.getLogger("wingdigitizer.cli.info").debug("a detail")
        return 0

    monkeypatch.setattr(info, "run", run)
    log = tmp_path / "v.log"
    argv = ["info", "x.json"]
    argv = ["-v", *argv] if where == "before the command" else [*argv, "-v"]
    assert main([*argv, "--log-file", str(log)]) == 0
    err = capsys.readouterr().err
    assert "INFO: a step" in err and "a detail" not in err  # -v: steps; -vv: debug
    assert "a step" in log.read_text() and "a detail" in log.read_text()  # the file gets all
    assert main(["info", "x.json"]) == 0
    assert "a step" not in capsys.readouterr().err  # quiet by default
    assert not [
        h
        for h in logging.getLogger("wingdigitizer").handlers
        if getattr(h, "_wingdigitizer_cli", False)
    ]  # main removed its handlers


def test_force_guards_an_output_that_is_an_input(tmp_path, capsys):
    calib = tmp_path / "c.json"
    save_calibration(locust_rig(), calib)
    before = calib.read_bytes()
    assert main(["export-calibration", str(calib), "-o", str(calib)]) == 2
    assert "--force" in capsys.readouterr().err and calib.read_bytes() == before


def test_one_module_per_command_and_every_command_takes_verbosity():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.choices and "calibrate" in a.choices)
    assert all(m.startswith("wingdigitizer.cli.") for m in COMMAND_MODULES)
    for name, p in sub.choices.items():
        opts = {s for a in p._actions for s in a.option_strings}
        assert {"-v", "--verbose", "--log-file"} <= opts, name


def test_python_dash_m_runs_the_cli():
    for mod in ("wingdigitizer", "wingdigitizer.cli"):
        r = subprocess.run(
            [sys.executable, "-m", mod, "--version"], capture_output=True, text=True, timeout=120
        )
        assert r.returncode == 0 and r.stdout.startswith("wingdigitizer "), r.stderr


def test_force_is_declared_once_however_often_it_is_asked_for():
    import argparse

    from wingdigitizer.cli import add_force
    from wingdigitizer.cli.options import add_output

    p = argparse.ArgumentParser()
    add_output(p, metavar="X", help="x")
    add_force(p)  # a helper asking again: no "conflicting option string" error
    assert p.parse_args(["-o", "x", "--force"]).force


_EXIT_SCRIPT = """
import atexit, sys, threading, time
from wingdigitizer.cli.entry import console_main, main

class Teardown:  # destroyed in the interpreter's teardown of this module, if there is one
    def __del__(self):
        sys.stderr.write("torn down\\n")

keep = Teardown()
atexit.register(lambda: sys.stderr.write("exit handler ran\\n"))
how = sys.argv[1]
if how == "thread":  # a thread that is not a daemon, still running when the command ends
    import wingdigitizer.cli.info as info

    def late():
        time.sleep(0.3)
        print("thread done", flush=True)

    def run(args, command=info.run):
        code = command(args)
        threading.Thread(target=late).start()
        return code

    info.run = run
argv = ["info", sys.argv[2]]
if how == "plain":
    sys.exit(main(argv))
console_main(argv)
"""


def _exit_run(tmp_path, how):
    path = tmp_path / "calib.json"
    save_calibration(locust_rig(), path)
    return subprocess.run(
        [sys.executable, "-c", _EXIT_SCRIPT, how, str(path)],
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_the_console_script_exits_without_the_interpreters_teardown(tmp_path):
    """`console_main` flushes the command's output, runs the exit handlers (project locks,
    multiprocessing, Dask) and leaves without the teardown of every imported module (0.3-0.4 s
    of CPU after an analysis or a batch); a plain `sys.exit(main())` tears down."""
    fast = _exit_run(tmp_path, "console")
    assert fast.returncode == 0, fast.stderr
    assert "cameras" in fast.stdout.lower()  # info's output, all of it flushed
    assert fast.stderr.splitlines() == ["exit handler ran"]
    plain = _exit_run(tmp_path, "plain")
    assert plain.returncode == 0 and plain.stdout == fast.stdout
    assert plain.stderr.splitlines() == ["exit handler ran", "torn down"]


def test_the_console_script_waits_for_a_running_thread(tmp_path):
    """A thread that is not a daemon still runs when the command ends: the normal exit, which
    waits for it (its output is not lost)."""
    r = _exit_run(tmp_path, "thread")
    assert r.returncode == 0, r.stderr
    assert r.stdout.rstrip().endswith("thread done")
    assert "torn down" in r.stderr


def test_the_console_script_passes_on_argparses_exit_codes(tmp_path):
    for argv, code in ((["--version"], 0), (["info"], 2), (["no-such-command"], 2)):
        r = subprocess.run(
            [sys.executable, "-m", "wingdigitizer", *argv],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert r.returncode == code, (argv, r.stderr)
    assert r.stderr.strip().splitlines()[-1].startswith("wingdigitizer: error:")
