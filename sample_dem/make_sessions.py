"""Regenerate the shipped simulated sessions: ``python sample_dem/make_sessions.py``.

One 5-minute 1 Hz session per sample-scene environment (stations OF1, LR1,
HR1, TB1) with the ``pixel-like`` phone, the synthetic five-constellation
ephemeris and seed 0, written gzip-compressed to
``sample_dem/sessions/<environment>/``.  Deterministic: rerunning gives
byte-identical files.
"""

from pathlib import Path

from gisvis.simulate.scenario import SCENARIOS, scenario_session, write_session

OUT = Path(__file__).resolve().parent / "sessions"


def main():
    total = 0
    for env in SCENARIOS:
        s = scenario_session(env, duration_s=300, rate_hz=1, phone="pixel-like", seed=0)
        paths = write_session(s, OUT / env, overwrite=True, compress=True)
        size = sum(p.stat().st_size for p in paths.values())
        total += size
        print(f"{env:15s} {SCENARIOS[env]}  {s.params['counts_per_satellite_epoch']}  {size / 1024:.0f} KiB")
    print(f"total {total / 1024:.0f} KiB")


if __name__ == "__main__":
    main()
