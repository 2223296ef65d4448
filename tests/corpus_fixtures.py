"""Flight-corpus renders shared by the test modules of one session (not a test module).

    from corpus_fixtures import corpus_sequence
    seq = corpus_sequence("hoverfly_junctions", frames=60, scale=0.5)

Renders once per (name, seed, frames, scale) per test session (the process) and hands the
same `~wingdigitizer.synthetic.corpus.CorpusSequence` to every caller: treat it as read-only.
The fixture `corpus` gives the same function to tests that prefer fixtures.
"""

from __future__ import annotations

import functools

import pytest

from wingdigitizer.synthetic import corpus as _corpus

#: Test sizes: half-size images (0.5) and 30 frames (0.6 beat), ~1-4 s a sequence here.
TEST_SCALE = 0.5
TEST_FRAMES = 30


@functools.cache
def corpus_sequence(
    name: str,
    seed: int = 0,
    frames: int = TEST_FRAMES,
    scale: float = TEST_SCALE,
    images: bool = True,
) -> _corpus.CorpusSequence:
    """`corpus.render` in memory, once per argument set in this process (``images=False``:
    the truth only, ~0.5 s)."""
    return _corpus.render(name, seed=seed, frames=frames, scale=scale, images=images)


@pytest.fixture(scope="session")
def corpus():
    """`corpus_sequence`, as a session fixture."""
    return corpus_sequence
