"""The two notebooks execute end to end in a real kernel, shrunk by JAXNAV_NOTEBOOK_TINY=1."""

from __future__ import annotations

import os
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

ROOT = Path(__file__).resolve().parent.parent


def run_notebook(name: str, tmp_path: Path, monkeypatch) -> nbformat.NotebookNode:
    monkeypatch.setenv("JAXNAV_NOTEBOOK_TINY", "1")
    monkeypatch.setenv("JAXNAV_RUN_DIR", str(tmp_path / "run"))
    monkeypatch.setenv("MUJOCO_GL", os.environ.get("MUJOCO_GL", "osmesa"))
    # The suite's persistent compile cache: the tiny notebook run compiles what the tests did.
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", os.environ["JAXNAV_TEST_CACHE"])
    monkeypatch.setenv("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")
    monkeypatch.setenv("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")
    nb = nbformat.read(ROOT / "notebooks" / f"{name}.ipynb", as_version=4)
    NotebookClient(nb, timeout=900, kernel_name="python3", resources={"metadata": {"path": str(ROOT)}}).execute()
    return nb


def outputs(nb: nbformat.NotebookNode) -> tuple[str, set[str]]:
    text, kinds = [], set()
    for cell in nb.cells:
        for o in cell.get("outputs", []):
            text.append(o.get("text", "") or "".join(o.get("data", {}).get("text/plain", "")))
            kinds.update(o.get("data", {}))
    return "\n".join(text), kinds


def test_quickstart_trains_plots_evaluates_and_renders(tmp_path, monkeypatch):
    nb = run_notebook("quickstart", tmp_path, monkeypatch)
    text, kinds = outputs(nb)
    run = tmp_path / "run"
    assert (run / "learning_curves.png").exists() and (run / "top_down.png").exists()
    assert (run / "episode.mp4").stat().st_size > 1000
    assert "success" in text and "image/png" in kinds and "text/html" in kinds  # table, plots, video


@pytest.mark.skipif(
    not (ROOT / "checkpoints" / "paper_full").exists(), reason="checkpoints/paper_full is not shipped in this checkout"
)
def test_evaluate_pretrained_loads_the_shipped_policy(tmp_path, monkeypatch):
    nb = run_notebook("evaluate_pretrained", tmp_path, monkeypatch)
    text, kinds = outputs(nb)
    assert "parameters" in text and "success" in text and "image/png" in kinds
    assert (tmp_path / "run" / "episode_300.mp4").stat().st_size > 1000
