"""Installed as ``wingdigitizer.resources``: data files only (see wingdigitizer/_resources.py)."""
