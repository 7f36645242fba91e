"""The README's Python examples run, as written, on the bundled sample scene.

Each ```python block of the README is a whole script: each is written to a file and run
in its own fresh interpreter (as a reader would paste and run it), in order, in one
temporary folder, so the batch example's worker processes start as they would for the
reader.  The files they write are then checked against the inputs they came from.
"""

import csv
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"


def python_blocks(text: str) -> list[str]:
    """The contents of the fenced ```python blocks of a Markdown text, in order."""
    return re.findall(r"^```python\n(.*?)^```$", text, flags=re.S | re.M)


def test_python_blocks_found_in_a_known_text():
    text = "x\n```python\na = 1\n```\n```bash\nls\n```\n```python\nb = 2\nc = 3\n```\n"
    assert python_blocks(text) == ["a = 1\n", "b = 2\nc = 3\n"]


def test_readme_python_section_runs(tmp_path):
    text = README.read_text(encoding="utf-8")
    blocks = python_blocks(text)
    section = text[text.index("## Python\n"):]
    section = section[:section.index("\n## ", 1)]
    # the examples are the Python section's, three of them: a sky mask, a position, a batch
    assert len(python_blocks(section)) == 3 and python_blocks(section) == blocks
    stdout = ""
    for i, block in enumerate(blocks):
        script = tmp_path / f"readme_example_{i}.py"
        script.write_text(block, encoding="utf-8")
        proc = subprocess.run([sys.executable, script.name], cwd=tmp_path, capture_output=True,
                              text=True, timeout=600)
        assert proc.returncode == 0, f"block {i}:\n{block}\n" + proc.stderr[-3000:]
        stdout += proc.stdout

    pyogrio = pytest.importorskip("pyogrio")
    from gisvis.sample import sample_paths, sample_sessions

    # the sky mask of HR1 and the position's map layers
    layers = {name for name, _ in pyogrio.list_layers(tmp_path / "hr1.gpkg")}
    assert "skymask_footprint" in layers
    foot = pyogrio.read_dataframe(tmp_path / "hr1.gpkg", layer="skymask_footprint")
    assert list(foot["station_id"]) == ["HR1"]
    assert (tmp_path / "lr1.gpkg").is_file()
    # the position's accuracy table: per solution, the median 2D distance of its fixes
    # from the antenna of the simulator's own truth file
    truth = pd.read_csv(sample_sessions()["low_rise"]["truth"])
    tx, ty = truth["x_m"].mean(), truth["y_m"].mean()
    fixes = pyogrio.read_dataframe(tmp_path / "lr1.gpkg", layer="fixes")
    acc = pyogrio.read_dataframe(tmp_path / "lr1.gpkg", layer="accuracy",
                                 read_geometry=False).set_index("solution")
    for solution in ("wls_all", "selected"):
        f = fixes[fixes["solution"] == solution]
        err = np.hypot(f.geometry.x - tx, f.geometry.y - ty)
        assert acc.loc[solution, "err_2d_median_m"] == pytest.approx(np.median(err), abs=1e-3)
    # the batch: one sky mask per row of the sample's station table
    with open(sample_paths()["stations"], newline="") as f:
        ids = sorted(row["station_id"] for row in csv.DictReader(f))
    batch_layers = {name for name, _ in pyogrio.list_layers(tmp_path / "stations.gpkg")}
    foot_layer = next(n for n in batch_layers if n.endswith("footprint"))
    got = pyogrio.read_dataframe(tmp_path / "stations.gpkg", layer=foot_layer)
    assert sorted(got["station_id"]) == ids
    assert f"{len(ids)} stations" in stdout
