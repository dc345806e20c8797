"""Shell completion through the real entry point: the script click installs, and completing a command and
an option of it."""

import os
import subprocess
import sys


def _occlusar(instruction: str, words: str = "", cword: int = 0) -> subprocess.CompletedProcess:
    env = {**os.environ, "_OCCLUSAR_COMPLETE": instruction, "COMP_WORDS": words, "COMP_CWORD": str(cword)}
    return subprocess.run([sys.executable, "-m", "occlusar"], env=env, capture_output=True, text=True, timeout=60)


def test_bash_source_prints_the_completion_script():
    p = _occlusar("bash_source")
    assert p.returncode == 0, p.stderr
    assert "_occlusar_completion()" in p.stdout and "complete -o nosort -F _occlusar_completion occlusar" in p.stdout


def test_a_command_and_its_options_complete():
    p = _occlusar("bash_complete", "occlusar comp", 1)
    assert p.returncode == 0, p.stderr
    assert p.stdout.split() == ["plain,composite"]
    p = _occlusar("bash_complete", "occlusar composite --estim", 2)
    assert p.returncode == 0, p.stderr
    assert p.stdout.split() == ["plain,--estimate-focal"]
    p = _occlusar("bash_complete", "occlusar ", 1)  # every command, none run
    names = [line.split(",", 1)[1] for line in p.stdout.split()]
    assert {"composite", "export", "reconstruct", "track"} <= set(names)
