"""notebooks/quickstart: the jupytext pair is in sync, and the notebook runs top to bottom at its CI sizes."""

from __future__ import annotations

import pathlib

import pytest

NOTEBOOKS = pathlib.Path(__file__).resolve().parent.parent / "notebooks"


def _sources(nb) -> list[tuple[str, str]]:
    return [(c.cell_type, c.source.strip()) for c in nb.cells]


def test_the_ipynb_matches_its_py_pair():
    jupytext = pytest.importorskip("jupytext")
    py = jupytext.read(NOTEBOOKS / "quickstart.py")
    ipynb = jupytext.read(NOTEBOOKS / "quickstart.ipynb")
    assert _sources(py) == _sources(ipynb), ("notebooks/quickstart.ipynb is out of date: run "
                                             "`uv run --extra test jupytext --sync notebooks/quickstart.py`")


def test_quickstart_executes(tmp_path, monkeypatch):
    jupytext = pytest.importorskip("jupytext")
    nbclient = pytest.importorskip("nbclient")
    nb = jupytext.read(NOTEBOOKS / "quickstart.py")
    monkeypatch.setenv("QUICKSTART_SCALE", "smoke")
    client = nbclient.NotebookClient(nb, timeout=900, kernel_name="python3",
                                     resources={"metadata": {"path": str(tmp_path)}})
    client.execute()
    outputs = "\n".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []))
    assert "camera 5: azimuth" in outputs and "success: True" in outputs
    assert "finetune: closed loop" in outputs and "camera,arm,episodes,seed" in outputs
    images = sum("image/png" in o.get("data", {}) for c in nb.cells for o in c.get("outputs", []))
    assert images >= 4
