"""gisvis._jit: where compiled kernels are cached, lazy compiles, the serial/parallel twins,
the CLI's one "compiling" line.

Cache placement is checked on the file system of fresh processes (numba resolves the
folder when a kernel module is imported): entries appear in the folder the rules name
and none under the package.  Kernel results are compared with numpy / ``math``
computed independently, and the two variants of a twin with each other, bit for bit.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import gisvis
from gisvis._jit import _user_cache_root, cache_dir

PKG = Path(gisvis.__file__).resolve().parent
ROOT = PKG.parent
SAMPLE_DSM = ROOT / "sample_dem" / "campus_dsm.tif"


def _run(code: str, env_extra: dict, drop=()) -> subprocess.CompletedProcess:
    """Run ``code`` in a fresh interpreter with the environment changed; fail on error."""
    env = {k: v for k, v in os.environ.items() if k not in drop}
    env.update(env_extra)
    p = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                       cwd=ROOT, timeout=900, check=False)
    assert p.returncode == 0, p.stderr
    return p


def _index_files(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.rglob("*.nbi"))


def _new_in_package(name_part: str, since: float) -> list[Path]:
    """numba cache files of ``name_part`` written under the package since ``since``."""
    return [p for p in PKG.rglob(f"*{name_part}*.nb[ic]") if p.stat().st_mtime >= since]


# -- the folder rules --------------------------------------------------------------------

def test_cache_dir_prefers_numba_cache_dir(monkeypatch, tmp_path):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "nc"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_dir() == tmp_path / "nc"


@pytest.mark.skipif(sys.platform in ("win32", "darwin"), reason="the XDG rule is Linux's")
def test_cache_dir_follows_xdg_then_home(monkeypatch, tmp_path):
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    import numba

    monkeypatch.setattr(numba.config, "CACHE_DIR", "")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_dir() == tmp_path / "xdg" / "gisvis" / "numba"
    # The XDG spec: a relative XDG_CACHE_HOME is invalid and ignored.
    monkeypatch.setenv("XDG_CACHE_HOME", "relative/cache")
    assert cache_dir() == Path.home() / ".cache" / "gisvis" / "numba"
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert cache_dir() == Path.home() / ".cache" / "gisvis" / "numba" == \
        _user_cache_root() / "gisvis" / "numba"


# -- cache placement in fresh processes ----------------------------------------------------

_ANY_INF = """
import json, numpy as np
from gisvis.horizon import _kernels as K
a = np.arange(12.0).reshape(3, 4); b = a.copy(); b[1, 2] = -np.inf
got = [bool(K.any_inf(a)), bool(K.any_inf(b))]
st = K.any_inf.stats
print(json.dumps({"got": got, "hits": sum(st.cache_hits.values()),
                  "misses": sum(st.cache_misses.values()), "path": st.cache_path}))
"""


def test_kernel_cache_in_numba_cache_dir_never_in_the_package(tmp_path):
    cache = tmp_path / "numba cache"  # a space: paths are not split anywhere
    start = time.time() - 1
    first = json.loads(_run(_ANY_INF, {"NUMBA_CACHE_DIR": str(cache)}).stdout)
    ref = [bool(np.isinf(np.arange(12.0)).any()), True]  # numpy, independently
    assert first["got"] == ref
    assert first["misses"] == 1 and first["hits"] == 0  # compiled: the folder was empty
    assert Path(first["path"]).is_relative_to(cache)
    assert any(n.startswith("_kernels.any_inf-") for n in _index_files(cache))
    assert _new_in_package("any_inf", start) == []
    # A second process loads it from there instead of compiling.
    second = json.loads(_run(_ANY_INF, {"NUMBA_CACHE_DIR": str(cache)}).stdout)
    assert second["got"] == ref and second["hits"] == 1 and second["misses"] == 0


@pytest.mark.skipif(sys.platform in ("win32", "darwin"), reason="the XDG rule is Linux's")
def test_without_numba_cache_dir_the_cache_is_per_user(tmp_path):
    xdg = tmp_path / "xdg"
    start = time.time() - 1
    out = json.loads(_run(_ANY_INF, {"XDG_CACHE_HOME": str(xdg)}, drop=("NUMBA_CACHE_DIR",)).stdout)
    assert Path(out["path"]).is_relative_to(xdg / "gisvis" / "numba")
    assert any(n.startswith("_kernels.any_inf-") for n in _index_files(xdg / "gisvis" / "numba"))
    assert _new_in_package("any_inf", start) == []


def test_unwritable_cache_folder_warns_and_still_computes(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    start = time.time() - 1
    code = ("import warnings; warnings.simplefilter('always')\n" + _ANY_INF)
    p = _run(code, {"NUMBA_CACHE_DIR": str(blocker / "sub")})
    assert json.loads(p.stdout)["got"] == [False, True]
    assert "GisvisWarning" in p.stderr and "not writable" in p.stderr
    assert "NUMBA_CACHE_DIR" in p.stderr  # names the setting that fixes it
    assert _new_in_package("any_inf", start) == []


# -- lazy compiles: a command compiles what it calls ----------------------------------------

_TWIN = """
import json, math, numpy as np
from gisvis.horizon import _kernels as K
t = np.linspace(-50.0, 50.0, 1001); t[0] = -np.inf
K.tan_to_deg(t)
print(json.dumps({"parallel_made": K.tan_to_deg._parallel is not None, "got": t.tolist()}))
"""


def test_small_call_compiles_only_the_serial_variant(tmp_path):
    cache = tmp_path / "c"
    out = json.loads(_run(_TWIN, {"NUMBA_CACHE_DIR": str(cache)}).stdout)
    src = np.linspace(-50.0, 50.0, 1001)
    src[0] = -np.inf
    assert out["got"] == [math.degrees(math.atan(v)) for v in src]  # libm, per element
    assert not out["parallel_made"]
    names = _index_files(cache)
    assert any(n.startswith("_kernels.tan_to_deg_serial-") for n in names)
    assert not any(n.startswith("_kernels.tan_to_deg-") for n in names)
    # Nothing else of the module was compiled by importing it.
    assert all(n.startswith("_kernels.tan_to_deg_serial-") for n in names), names


def test_twin_variants_agree_bit_for_bit():
    from gisvis.horizon import _kernels as K

    rng = np.random.default_rng(7)
    n = 1 << 15  # above the threshold: the parallel variant
    t = rng.normal(0.0, 3.0, n)
    t[::97] = -np.inf
    par = t.copy()
    K.tan_to_deg(par)
    ser = t.copy()
    K.tan_to_deg.serial()(ser)
    assert K.tan_to_deg._parallel is not None
    np.testing.assert_array_equal(par, ser)
    some = rng.integers(0, n, 200)
    np.testing.assert_array_equal(par[some], [math.degrees(math.atan(v)) for v in t[some]])


def test_twin_pickles_by_reference():
    import pickle

    from gisvis.horizon import _kernels as K

    assert pickle.loads(pickle.dumps(K.tan_to_deg)) is K.tan_to_deg  # a worker's own twin


def test_serial_below_needs_parallel():
    from gisvis._jit import jit

    with pytest.raises(ValueError, match="parallel=True"):
        jit(serial_below=(0, 10))(lambda a: a)


# -- the compiling notice ------------------------------------------------------------------

_NOTICE = """
import json, numpy as np
from gisvis._jit import compile_notice
seen = []
with compile_notice(seen.append):
    from gisvis.horizon import _kernels as K
    a = np.ones((2, 2))
    K.any_inf(a)
    K.tan_to_deg(np.zeros(3))
print(json.dumps(seen))
"""


def test_compile_notice_once_on_a_cold_cache_never_on_a_warm_one(tmp_path):
    cache = tmp_path / "c"
    cold = json.loads(_run(_NOTICE, {"NUMBA_CACHE_DIR": str(cache)}).stdout)
    assert len(cold) == 1  # two kernels compiled, one line
    assert cold[0].startswith("compiling numerical kernels") and str(cache) in cold[0]
    warm = json.loads(_run(_NOTICE, {"NUMBA_CACHE_DIR": str(cache)}).stdout)
    assert warm == []


@pytest.mark.skipif(not SAMPLE_DSM.is_file(), reason="sample DSM missing")
@pytest.mark.parametrize("quiet", [False, True])
def test_cli_says_once_that_it_compiles_unless_quiet(tmp_path, quiet):
    out = tmp_path / "mask.csv"
    code = ("import sys; from gisvis.cli.main import cli; sys.argv = ['gisvis'] + sys.argv[1:]; "
            "cli()")
    args = ["horizon", "point", str(SAMPLE_DSM), "--x", "358770", "--y", "177665",
            "-o", str(out)] + (["--quiet"] if quiet else [])
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "c")}
    p = subprocess.run([sys.executable, "-c", code, *args], env=env, capture_output=True,
                       text=True, cwd=ROOT, timeout=900, check=False)
    assert p.returncode == 0, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.startswith("compiling numerical kernels")]
    assert len(lines) == (0 if quiet else 1), p.stderr
    assert out.is_file()


@pytest.mark.skipif(not SAMPLE_DSM.is_file(), reason="sample DSM missing")
def test_cli_in_memory_runner_output_stays_the_commands_own(tmp_path):
    # click's CliRunner captures stderr in memory: a cold cache must not add the line to
    # the output that tests compare exactly.
    code = f"""
import json
from click.testing import CliRunner
from gisvis.cli.main import cli
r = CliRunner().invoke(cli, ["horizon", "point", {str(SAMPLE_DSM)!r}, "--x", "358770",
                             "--y", "177665", "-o", {str(tmp_path / "m.csv")!r}])
from gisvis.horizon import _kernels as K
print(json.dumps({{"output": r.output, "code": r.exit_code,
                   "compiled": sum(K.batch_rays_serial.stats.cache_misses.values())}}))
"""
    out = json.loads(_run(code, {"NUMBA_CACHE_DIR": str(tmp_path / "c")}).stdout.splitlines()[-1])
    assert out["code"] == 0 and out["compiled"] == 1  # it did compile
    lines = out["output"].splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"{tmp_path / 'm.csv'}: 360 azimuths")


# -- fewest specialisations, no kernel or library the command does not use -----------------

_ONE_STATION = """
import json, sys
from gisvis.cli.main import cli
sys.argv = ["gisvis", "horizon", "point", sys.argv[1], "--x", "358770", "--y", "177665",
            "--mode", sys.argv[2], "-o", sys.argv[3], "--quiet"]
try:
    cli()
except SystemExit as exc:
    assert not exc.code, exc.code
from gisvis.horizon import _kernels as K
sigs = {}
for name, obj in vars(K).items():
    for tag, d in (("", obj), ("_serial", getattr(obj, "_serial", None)),
                   ("_parallel", getattr(obj, "_parallel", None))):
        if hasattr(d, "signatures") and d.signatures:
            sigs[name + tag] = [str(s) for s in d.signatures]
print(json.dumps({"sigs": sigs, "modules": sorted(m for m in sys.modules
                  if m.split(".")[0] in ("pandas", "geopandas", "shapely")
                  or m.startswith("gisvis.gnss"))}))
"""


@pytest.mark.skipif(not SAMPLE_DSM.is_file(), reason="sample DSM missing")
@pytest.mark.parametrize("mode", ["ray", "sector"])
def test_cold_horizon_point_compiles_each_kernel_once_and_imports_no_tables(tmp_path, mode):
    # A literal argument (-1, 4, True) makes numba compile a second specialisation of the
    # callee; the kernels pass typed values instead.  Writing one mask to CSV needs neither
    # pandas nor the GNSS code.
    out = tmp_path / "m.csv"
    p = subprocess.run([sys.executable, "-c", _ONE_STATION, str(SAMPLE_DSM), mode, str(out)],
                       env={**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "c")},
                       capture_output=True, text=True, cwd=ROOT, timeout=900, check=False)
    assert p.returncode == 0, p.stderr
    got = json.loads(p.stdout.splitlines()[-1])
    assert got["sigs"], "nothing compiled: the cache was not cold"
    assert {k: v for k, v in got["sigs"].items() if len(v) > 1} == {}
    assert got["modules"] == []
    assert out.is_file()
