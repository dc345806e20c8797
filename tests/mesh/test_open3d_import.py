"""The mesh stage's open3d import leaves out the visualization subpackage (dash, plotly) until it is used."""

import subprocess
import sys

PROBE = """
import sys
from occlusar.mesh.open3d_import import open3d
o3d = open3d()
assert len(o3d.geometry.TriangleMesh.create_box().triangles) == 12
import open3d
assert open3d is o3d
deferred = not any(m in sys.modules for m in ("dash", "plotly", "open3d.visualization.draw_plotly"))
assert callable(o3d.visualization.draw_plotly)  # the first use imports the real subpackage
assert "dash" in sys.modules and sys.modules["open3d.visualization"] is o3d.visualization
from open3d.visualization import rendering
print("deferred" if deferred else "imported")
"""


def test_visualization_is_imported_on_first_use_only():
    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["deferred"]
