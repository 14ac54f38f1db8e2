"""The real client: ParaView (Debian ``paraview``, ``python3-paraview``) opens a result with
its default reader, warps it by the displacement and colours it by D (``make test``
installs ParaView and ``xvfb``; the Debian build renders only under an X server)."""

import json
import shutil
import subprocess
from pathlib import Path

import pytest

from contactdamage.run import run_scene
from contactdamage.scene import load_scene

SCRIPT = Path(__file__).with_name("paraview_render.py")


@pytest.mark.serial
def test_paraview_shows_the_damage_band(tmp_path):
    if not (shutil.which("pvpython") and shutil.which("xvfb-run")):
        pytest.skip("ParaView or xvfb is not installed (make test installs them)")
    # The gradient notched bar pulled past its peak: a damage band across the notch.
    scene = load_scene("notched_bar", ["geometry.mesh_size=0.01", "loading.value=4e-5",
                                       "loading.steps=20", 'solver.scheme="staggered"',
                                       "output.plots=false"])
    summary = run_scene(scene, tmp_path / "bar", quiet=True)
    png = tmp_path / "damage.png"
    done = subprocess.run(["xvfb-run", "-a", "pvpython", str(SCRIPT), str(tmp_path / "bar"),
                           str(png)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    seen = json.loads(done.stdout.strip().splitlines()[-1])
    assert seen["reader"] == "Xdmf3ReaderS"  # ParaView's own choice for .xdmf
    # t = 0 and every step: 20 load steps and the cut ones past the peak (how many depends
    # on rounding: 0 on the reference BLAS, 3 on OpenBLAS)
    assert summary["steps"] >= 20 and seen["times"] == summary["steps"] + 1
    assert {"D", "D_t", "D_c", "von_mises"} <= set(seen["cell_arrays"])
    assert seen["D_range"][0] == 0.0 and seen["D_range"][1] > 0.99
    # Coloured, not grey: deep red where the band is broken, blue where the bar is sound
    # (measured 0.9 % and 2.6 % of the picture's pixels, 667 colours).
    assert seen["red_share"] > 2e-3 and seen["blue_share"] > 1e-2 and seen["colours"] > 50
    assert png.stat().st_size > 0
