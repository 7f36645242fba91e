"""Mutation fuzzing of every public reader (issue 21, deliverable 2).

Each mutant of a real file (see :mod:`fuzzlib` for the seeds, mutation kinds and the
per-reader oracles) must either parse into finite, in-range values or raise a
:class:`gisvis.errors.GisvisError` subclass, within the per-mutant time limit and the
worker's memory limit.  The short run (24 mutants per reader) is part of the normal test
command; ``pytest -m fuzz tests/fuzz`` runs 1,000 per reader and prints the issue's table
(``benchmarks/fuzz_readers.py`` does the same from the command line).
"""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

import fuzzlib

SHORT = 24
LONG = 1000


@pytest.fixture(scope="session")
def seed_dir(shared_data, tmp_path_factory):
    try:
        return fuzzlib.make_seeds(tmp_path_factory.mktemp("fuzz_seeds"))
    except FileNotFoundError as exc:
        pytest.skip(f"fuzz seed missing: {exc}")


def _report(result):
    lines = [f"{r['i']} [{r.get('mode', '')}] {r['mutation']}: {r['outcome']}: {r.get('detail', '')}"
             for r in result.failures()]
    return f"{result.target}: {result.counts()}\n" + "\n".join(lines[:30])


@pytest.mark.parametrize("name", list(fuzzlib.TARGETS_BY_NAME))
def test_short_run(name, seed_dir, tmp_path):
    target = fuzzlib.TARGETS_BY_NAME[name]
    result = fuzzlib.run_target(target, SHORT, seed_dir, tmp_path)
    assert len(result.records) == SHORT
    # The seeds themselves must parse (else every mutant's error would be vacuous).
    assert result.counts()["parsed"] > 0, _report(result)
    assert not result.failures(), _report(result)


def test_mutants_are_reproducible(seed_dir, tmp_path):
    # Same (target, index) -> the same bytes, so a failing case is rebuilt from its row.
    for target in fuzzlib.TARGETS:
        for i in (3, 14):
            a, da = fuzzlib.mutant(target, i, seed_dir, tmp_path / "a")
            b, db = fuzzlib.mutant(target, i, seed_dir, tmp_path / "b")
            assert da == db, (target.name, i)
            if "semantic:" in da:
                continue  # library-written bytes may embed timestamps; the edit is what repeats
            assert a.read_bytes() == b.read_bytes(), (target.name, i, da)


def test_a_dying_worker_is_charged_to_its_mutant(seed_dir, tmp_path):
    # A reader that aborts the process (as lazrs did) must not take pytest or the other
    # mutants with it: the worker is restarted after the mutant it was reading.
    result = fuzzlib.run_target(fuzzlib.PROBES["abort probe"], 3, seed_dir, tmp_path)
    assert [r["outcome"] for r in result.records] == ["other exception"] * 3
    assert all("process died" in r["detail"] for r in result.records)


@pytest.mark.fuzz
def test_long_run(seed_dir, tmp_path):
    results = [fuzzlib.run_target(t, LONG, seed_dir, tmp_path) for t in fuzzlib.TARGETS]
    print("\n" + fuzzlib.table(results))
    bad = [_report(r) for r in results if r.failures()]
    assert not bad, "\n\n".join(bad)
