"""Open a result in ParaView as a user does, render its damage, and say what it shows.

Run by ``tests/test_paraview.py`` as ``xvfb-run -a pvpython tests/paraview_render.py
<results folder> <png>`` (Debian's ParaView cannot render off-screen without an X
server). ParaView's default reader opens ``fields.xdmf``; the last step is warped by the
displacement and coloured by ``D``, as a user would; the picture is saved and read back.
The last line printed is a JSON summary for the test.
"""

import json
import sys

from paraview import simple as pv
from vtkmodules.util.numpy_support import vtk_to_numpy
from vtkmodules.vtkIOImage import vtkPNGReader

folder, png = sys.argv[1], sys.argv[2]
reader = pv.OpenDataFile(folder + "/fields.xdmf")  # the reader ParaView picks by default
times = list(reader.TimestepValues)
pv.GetAnimationScene().UpdateAnimationUsingDataTimeSteps()
pv.GetAnimationScene().AnimationTime = times[-1]
warp = pv.WarpByVector(Input=reader, Vectors=["POINTS", "displacement"], ScaleFactor=200.0)
view = pv.GetActiveViewOrCreate("RenderView")
view.OrientationAxesVisibility = 0
display = pv.Show(warp, view)
pv.ColorBy(display, ("CELLS", "D"))
lut = pv.GetColorTransferFunction("D")
lut.RescaleTransferFunction(0.0, 1.0)
display.SetScalarBarVisibility(view, True)
bar = pv.GetScalarBar(lut, view)
bar.Title, bar.ComponentTitle = "D", ""
bar.Orientation, bar.WindowLocation = "Horizontal", "Lower Center"
view.ResetCamera()
view.GetActiveCamera().Zoom(1.9)
pv.Render(view)
pv.SaveScreenshot(png, view, ImageResolution=[800, 400])

cells = warp.GetCellDataInformation()
image = vtkPNGReader()
image.SetFileName(png)
image.Update()
rgb = vtk_to_numpy(image.GetOutput().GetPointData().GetScalars())[:, :3].astype(int)
red = (rgb[:, 0] > 150) & (rgb[:, 1] < 80) & (rgb[:, 2] < 80)  # D near 1 (cool to warm)
blue = (rgb[:, 2] > 150) & (rgb[:, 0] < 90)  # D near 0
print(json.dumps({
    "reader": reader.GetXMLName(),
    "times": len(times),
    "cell_arrays": [cells.GetArray(i).GetName() for i in range(cells.GetNumberOfArrays())],
    "D_range": list(cells.GetArray("D").GetRange()),
    "red_share": float(red.mean()),
    "blue_share": float(blue.mean()),
    "colours": int(len({tuple(c) for c in rgb[::7]})),
}))
