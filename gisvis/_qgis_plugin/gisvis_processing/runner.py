"""Running the ``gisvis`` command line from a Processing algorithm.

* **Which command**: Processing's setting ``GISVIS_EXECUTABLE`` (options page of the
  provider), whose default is the path ``gisvis qgis install-plugin`` recorded in
  ``gisvis.json`` beside this file; a Python interpreter there runs
  ``python -m gisvis.cli.main``.
* **Progress**: the CLI draws tqdm bars on stderr (``desc:  42%|####  | 42/100``);
  each percentage read there goes to ``feedback.setProgress``.  Other lines go to the
  log panel, so a command's report (e.g. the drop report of ``gisvis position``)
  shows there.
* **Cancel**: the process (its whole process group) is killed; the algorithms let the
  CLI write into a private temporary folder and move the results to their
  destinations only after success, so nothing partial is left.
* **Errors**: a failing command prints ``Error: <message>`` as its last line; that
  line becomes the :class:`QgsProcessingException`.
"""

import json
import os
import queue
import re
import shlex
import shutil
import signal
import subprocess
import tempfile
import threading
import time
from pathlib import Path

from qgis.core import QgsProcessingException, QgsProcessingUtils

EXECUTABLE_SETTING = "GISVIS_EXECUTABLE"
RECORD = Path(__file__).resolve().parent / "gisvis.json"
# a tqdm bar: "horizons:  42%|####      | 42/100 [...]"
_PERCENT = re.compile(r"(\d{1,3})%\|")
_POLL_S = 0.05


def recorded_executable() -> str:
    """The gisvis command recorded at install time, else ``gisvis`` from ``PATH``."""
    try:
        exe = json.loads(RECORD.read_text(encoding="utf-8")).get("executable") or ""
    except (OSError, ValueError, AttributeError):
        exe = ""
    return exe or shutil.which("gisvis") or "gisvis"


def executable() -> str:
    """The gisvis command to run: the provider setting, else the recorded one."""
    try:
        from processing.core.ProcessingConfig import ProcessingConfig

        exe = ProcessingConfig.getSetting(EXECUTABLE_SETTING)
    except Exception:
        exe = None
    return str(exe).strip() if exe else recorded_executable()


def command() -> list:
    """The argv prefix that runs gisvis (``[gisvis]`` or ``[python, -m, gisvis.cli.main]``)."""
    exe = executable()
    if not Path(exe).is_file() and shutil.which(exe) is None:
        raise QgsProcessingException(
            f"gisvis executable not found: {exe!r}; set it in Settings > Options > "
            "Processing > Providers > gisvis (or rerun 'gisvis qgis install-plugin')")
    if Path(exe).name.lower().startswith("python"):
        return [exe, "-m", "gisvis.cli.main"]
    return [exe]


class WorkDir:
    """A private temporary folder for one run; removed on exit whatever happened."""

    def __enter__(self) -> Path:
        self.path = Path(tempfile.mkdtemp(prefix="gisvis_", dir=QgsProcessingUtils.tempFolder()))
        return self.path

    def __exit__(self, *exc):
        shutil.rmtree(self.path, ignore_errors=True)
        return False


def _child_env() -> dict:
    env = dict(os.environ)
    # QGIS's own Python paths must not leak into gisvis's interpreter
    for k in ("PYTHONPATH", "PYTHONHOME", "PYTHONSTARTUP"):
        env.pop(k, None)
    env["PYTHONUNBUFFERED"] = "1"
    env.setdefault("PYTHONIOENCODING", "utf-8")
    return env


def _reader(stream, kind, q):
    """Split a stream on ``\\n`` and ``\\r`` (tqdm redraws with ``\\r``) into a queue."""
    buf = ""
    for chunk in iter(lambda: stream.read1(4096) if hasattr(stream, "read1")
                      else stream.read(4096), b""):
        buf += chunk.decode("utf-8", errors="replace")
        parts = re.split(r"[\r\n]", buf)
        buf = parts.pop()
        for p in parts:
            q.put((kind, p))
    if buf:
        q.put((kind, buf))
    stream.close()
    q.put((kind, None))


def _kill(proc):
    try:
        if os.name == "posix":
            os.killpg(proc.pid, signal.SIGKILL)
        else:
            proc.kill()
    except (OSError, ProcessLookupError):
        pass
    proc.wait()


def run_gisvis(args, feedback, *, progress=(0.0, 100.0), shown=None) -> list:
    """Run ``gisvis ARGS``; progress, log lines and Cancel through ``feedback``.

    Parameters
    ----------
    args : sequence of str
        Arguments after ``gisvis``.
    feedback : QgsProcessingFeedback
    progress : (float, float)
        The share of the algorithm's progress bar this command fills, percent.
    shown : dict, optional
        Text replaced in the lines shown in the log (a private folder by the
        destination the files move to).

    Returns
    -------
    list of str
        The command's stdout lines (its results, e.g. the shadow-matching position).

    Raises
    ------
    QgsProcessingException
        The command failed (its ``Error:`` line), or was cancelled.
    """
    cmd = command() + [str(a) for a in args]
    feedback.pushCommandInfo(" ".join(shlex.quote(a) for a in cmd))
    lo, hi = progress
    kw = {"start_new_session": True} if os.name == "posix" else {
        "creationflags": getattr(subprocess, "CREATE_NEW_PROCESS_GROUP", 0)}
    try:
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                stdin=subprocess.DEVNULL, env=_child_env(), **kw)
    except OSError as exc:
        raise QgsProcessingException(f"cannot run {cmd[0]}: {exc}") from None
    q = queue.Queue()
    threads = [threading.Thread(target=_reader, args=(s, k, q), daemon=True)
               for s, k in ((proc.stdout, "out"), (proc.stderr, "err"))]
    for t in threads:
        t.start()
    out, err, open_streams = [], [], 2
    while open_streams:
        if feedback is not None and feedback.isCanceled():
            _kill(proc)
            raise QgsProcessingException("cancelled: gisvis was stopped; no output was written")
        try:
            kind, line = q.get(timeout=_POLL_S)
        except queue.Empty:
            continue
        if line is None:
            open_streams -= 1
            continue
        for a, b in (shown or {}).items():
            line = line.replace(a, b)
        if kind == "out":
            out.append(line)
            if line.strip():
                feedback.pushInfo(line)
            continue
        m = _PERCENT.search(line)
        if m:
            feedback.setProgress(lo + (hi - lo) * min(int(m.group(1)), 100) / 100.0)
        elif line.strip():
            err.append(line)
            feedback.pushConsoleInfo(line)
    while proc.poll() is None:  # the streams closed; the process ends next
        if feedback.isCanceled():
            _kill(proc)
            raise QgsProcessingException("cancelled: gisvis was stopped; no output was written")
        time.sleep(_POLL_S)
    if proc.returncode != 0:
        errors = [e for e in err if e.startswith("Error:")]
        msg = (errors[-1][len("Error:"):].strip() if errors
               else (err[-1] if err else f"gisvis exited with status {proc.returncode}"))
        raise QgsProcessingException(msg)
    feedback.setProgress(hi)
    return out


def has_option(subcommand, flag: str) -> bool:
    """Whether ``gisvis SUBCOMMAND --help`` lists ``flag`` (options newer gisvis releases add)."""
    try:
        r = subprocess.run(command() + list(subcommand) + ["--help"], capture_output=True,
                           text=True, env=_child_env(), timeout=120)
    except (OSError, subprocess.TimeoutExpired):
        return False
    pattern = rf"(^|[\s,]){re.escape(flag)}([\s=,]|$)"
    return re.search(pattern, r.stdout, re.MULTILINE) is not None


def move_output(src, dest) -> Path:
    """Move a finished file (and its ``.qml`` style) to its destination, replacing it."""
    src, dest = Path(src), Path(dest)
    dest.parent.mkdir(parents=True, exist_ok=True)
    qml = src.with_suffix(".qml")
    if qml.is_file():
        shutil.move(str(qml), str(dest.with_suffix(".qml")))
    shutil.move(str(src), str(dest))
    return dest
