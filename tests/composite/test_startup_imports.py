"""What the composite command imports before its first frame: heavy modules that the first frame does not need
stay out (each costs start-up CPU time on every run)."""

import subprocess
import sys


def test_composite_command_module_leaves_scipy_spatial_and_numba_unimported():
    code = (
        "import sys, occlusar.commands.composite; "
        "print(','.join(m for m in ('scipy.spatial', 'numba', 'networkx', 'open3d') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "", f"imported at start-up: {out.stdout.strip()}"
