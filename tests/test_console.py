import subprocess
import sys

from occlusar.console import SilentBar, progress


def test_hidden_bar_passes_the_items_through(monkeypatch):
    monkeypatch.delenv("OCCLUSAR_PROGRESS", raising=False)
    bar = progress([3, 1, 2], total=3, desc="x", unit="img")  # pytest's stderr is not a terminal
    assert isinstance(bar, SilentBar)
    assert list(bar) == [3, 1, 2]
    with progress(total=5) as counted:
        counted.update(2)
        counted.set_postfix(lost=0)
    assert list(progress()) == []


def test_shown_bar_is_tqdm(monkeypatch):
    monkeypatch.setenv("OCCLUSAR_PROGRESS", "1")
    bar = progress([1, 2], total=2)
    try:
        assert type(bar).__module__.startswith("tqdm")
        assert list(bar) == [1, 2]
    finally:
        bar.close()


def test_start_imports_neither_tqdm_nor_metadata():
    """A command's start (the console and the workspace modules) leaves both for later: they cost tens of
    CPU milliseconds before a first frame."""
    code = (
        "import sys, occlusar.console, occlusar.workspace; "
        "print(sorted(m for m in ('tqdm', 'importlib.metadata') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
