"""Mutation-fuzz every public gisvis reader and print issue 21's table.

Usage::

    .venv/bin/python benchmarks/fuzz_readers.py --mutants 1000 [--reader read_nav] [--json out.json]
    git archive <commit> gisvis | tar -x -C /tmp/before   # a baseline tree, then
    .venv/bin/python benchmarks/fuzz_readers.py --mutants 300 --baseline /tmp/before

Seeds are real files from ``../shared/data`` and files the product writes from them; the
mutation kinds, the per-reader oracles and the worker subprocesses (memory limit,
per-mutant alarm, restart after an abort) are :mod:`tests/fuzz/fuzzlib.py`, the same code
the test suite runs (``pytest tests/fuzz`` for 24 mutants per reader, ``pytest -m fuzz``
for 1,000).  Columns: mutants; parsed (finite, in-range values); gisvis error (a
``GisvisError`` subclass); other exception (anything else, a timeout or a dead worker);
accepted nonsense (parsed, but a value the oracle refuses).  Every row of the last two
columns is listed below the table with its mutant index, so it can be rebuilt with
``fuzzlib.mutant(target, i, seed_dir, out_dir)``.  With ``--baseline``, the same mutants
also run on an older ``gisvis`` tree and each cell reads ``ours (baseline)``; both then
read every mutant with ``on_bad_lines="error"`` (without it odd mutants use ``"skip"``).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "fuzz"))

import fuzzlib


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mutants", type=int, default=200, help="mutants per reader")
    ap.add_argument("--reader", action="append", help="only these rows (repeatable)")
    ap.add_argument("--start", type=int, default=0, help="first mutant index")
    ap.add_argument("--json", help="write every mutant's record here")
    ap.add_argument("--work-dir", help="scratch folder (default: a temporary one)")
    ap.add_argument("--baseline", help="folder holding an older gisvis package tree to compare")
    args = ap.parse_args(argv)
    targets = [t for t in fuzzlib.TARGETS if not args.reader or t.name in args.reader
               or t.name.split(" ")[0] in args.reader]
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(args.work_dir or tmp)
        try:
            seeds = fuzzlib.make_seeds(work / "seeds")
        except FileNotFoundError as exc:
            sys.exit(f"seed missing: {exc} (needs ../shared/data)")
        results, base, secs = [], [], []
        for t in targets:
            t0 = time.perf_counter()
            results.append(fuzzlib.run_target(t, args.mutants, seeds, work / "run", start=args.start,
                                              error_only=bool(args.baseline)))
            secs.append(time.perf_counter() - t0)
            print(f"{t.name}: {results[-1].counts()} ({secs[-1]:.0f} s)", file=sys.stderr, flush=True)
            if args.baseline:
                base.append(fuzzlib.run_target(t, args.mutants, seeds, work / "run", start=args.start,
                                               baseline=args.baseline))
                print(f"  baseline: {base[-1].counts()}", file=sys.stderr, flush=True)
    print(fuzzlib.table(results, base or None))
    total = sum(len(r.records) for r in results)
    print(f"\n{total} mutants in {sum(secs):.0f} s "
          f"({1000 * sum(secs) / max(total, 1):.0f} ms per mutant incl. worker start-up)")
    fails = [f for r in results for f in r.failures()]
    if fails:
        print("\nother exceptions and accepted nonsense:")
        for f in fails:
            print(f"- `{f['target']}` #{f['i']} [{f.get('mode', '')}] {f['mutation']}: "
                  f"{f['outcome']}: {f.get('detail', '')}")
    if args.json:
        Path(args.json).write_text(json.dumps([r.records for r in results], indent=1))
    return 1 if fails else 0


if __name__ == "__main__":
    sys.exit(main())
