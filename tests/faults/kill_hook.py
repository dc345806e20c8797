"""SIGKILL a command at a chosen point of one of its stages, for the resume tests.

`kill_at(target)` is Python source for `run_cli`'s `inject` (or `python -c SOURCE + main()`): run in the
command's process before the CLI starts, it wraps `Workspace.run_stage`, `atomic.replace` and
`Executor.map` so that the process SIGKILLs itself

- "<stage>": when that stage's body starts (the manifest already says "running");
- "<stage>@<n>": just before the stage's n-th atomic rename (its temporary complete, n-1 outputs already
  renamed), counting too the items the executor's worker processes finish (per-view stages, whose files
  are renamed in the workers, which this process does not see).

Only this process is patched; a stage that is skipped (done before) counts nothing.
"""

KILL_SOURCE = """
import contextlib as _contextlib, os as _os, signal as _signal
import occlusar.atomic as _atomic, occlusar.executors as _executors, occlusar.workspace as _workspace

_target = {target!r}
_name, _, _n = _target.partition("@")
_state = {{"stage": None, "count": 0}}


def _kill():
    _os.kill(_os.getpid(), _signal.SIGKILL)


def _count():
    if _n and _state["stage"] == _name:
        _state["count"] += 1
        if _state["count"] == int(_n):
            _kill()


_run_stage = _workspace.Workspace.run_stage


@_contextlib.contextmanager
def _run_stage_with_kill(self, name, *args, **kwargs):
    with _run_stage(self, name, *args, **kwargs) as st:
        if st.skipped:
            yield st
            return
        outer = dict(_state)
        _state.update(stage=name, count=0)
        if name == _target:
            _kill()
        try:
            yield st
        finally:
            _state.update(outer)


_replace = _atomic.replace


def _replace_with_kill(src, dst):
    _count()
    return _replace(src, dst)


_map = _executors.Executor.map


def _map_with_kill(self, fn, items, args=(), desc="items", workspace=None, on_done=None):
    items, done = list(items), on_done or (lambda item, result: None)
    in_workers = self.cfg.kind == "dask" or (self.num_workers > 1 and len(items) > 1)

    def counted(item, result):
        if in_workers:  # renamed in a worker: count it here, where the hook runs
            _count()
        done(item, result)

    return _map(self, fn, items, args, desc, workspace, counted)


_workspace.Workspace.run_stage = _run_stage_with_kill
_atomic.replace = _replace_with_kill
_executors.Executor.map = _map_with_kill
"""


def kill_at(target: str) -> str:
    """Python source that SIGKILLs this process at `target` ("<stage>" or "<stage>@<n>", module docstring)."""
    return KILL_SOURCE.format(target=target)
