"""The composite command's start-up leaves PIL out: only the --preview image needs it, and its import is on
the way to a video's first frame."""

import subprocess
import sys


def test_composite_command_module_leaves_pil_unimported():
    code = "import sys, occlusar.commands.composite; print('PIL' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
