"""VTK's volume mappers set up to render exactly what our caster renders, offscreen.

The peer gets our windowed float32 values, placed so that VTK's world is our world (display
millimetres, volume centred at the origin), our transfer function as VTK functions with our
reference step as the scalar opacity unit distance, our world sample distance with every
automatic adjustment off, and our cyclopean camera as a symmetric perspective camera.

Offscreen rendering without a display: the PyPI wheel picks its OpenGL window class at run
time from ``VTK_DEFAULT_OPENGL_WINDOW``; ``vtkEGLRenderWindow`` works on Mesa's EGL here
(``vtkOSOpenGLRenderWindow`` needs a system libOSMesa).

VTK and moderngl then share Mesa's one EGL display, and VTK terminates it when the window
that first initialised it goes away, taking every other context on it along. So
:func:`open_display` must run before our own context is created, and keeps its window for
the life of the process.
"""

from __future__ import annotations

import math
import os
import re

import numpy as np
import vtkmodules.vtkRenderingOpenGL2  # registers the OpenGL render window classes
import vtkmodules.vtkRenderingVolumeOpenGL2  # noqa: F401  (registers the OpenGL volume mappers)
from vtkmodules.util.numpy_support import numpy_to_vtk, vtk_to_numpy
from vtkmodules.vtkCommonCore import vtkMultiThreader, vtkUnsignedCharArray, vtkVersion
from vtkmodules.vtkCommonDataModel import vtkImageData, vtkPiecewiseFunction
from vtkmodules.vtkRenderingCore import (
    vtkColorTransferFunction,
    vtkRenderer,
    vtkRenderWindow,
    vtkVolume,
    vtkVolumeProperty,
)
from vtkmodules.vtkRenderingVolume import (
    vtkFixedPointVolumeRayCastMapper,
    vtkGPUVolumeRayCastMapper,
)

from renderer.march import MarchInputs
from renderer.scene import Scene

#: Peer name -> VTK mapper class.
MAPPERS = {
    "vtk_fixedpoint": vtkFixedPointVolumeRayCastMapper,
    "vtk_gpu": vtkGPUVolumeRayCastMapper,
}


#: The window that owns VTK's EGL display; never finalised (see the module docstring).
_DISPLAY_OWNER: list[vtkRenderWindow] = []


def open_display() -> None:
    """Initialise VTK's EGL display before any other EGL user, and keep it open."""
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    if not _DISPLAY_OWNER:
        window = vtkRenderWindow()
        window.SetOffScreenRendering(1)
        window.SetSize(1, 1)
        window.AddRenderer(vtkRenderer())
        window.Render()
        _DISPLAY_OWNER.append(window)


def vtk_version() -> str:
    """VTK's version string."""
    return vtkVersion.GetVTKVersion()


def gl_renderer() -> str:
    """The OpenGL renderer string of VTK's contexts (after :func:`open_display`)."""
    match = re.search(r"OpenGL renderer string:\s*(.+)", _DISPLAY_OWNER[0].ReportCapabilities())
    return match.group(1).strip() if match else "unknown"


def vtk_default_threads() -> int:
    """Threads vtkMultiThreader (and so the fixed-point mapper) uses by default."""
    return vtkMultiThreader.GetGlobalDefaultNumberOfThreads()


def image_data(inputs: MarchInputs) -> vtkImageData:
    """Our values as vtkImageData whose voxel centres sit where ours do in the world.

    Our texture coordinate ``(i + 0.5) / n`` is voxel ``i``'s centre, so VTK's origin is the
    world position of texture ``0.5 / n`` and its spacing the world length of one voxel.
    """
    values = inputs.values
    nz, ny, nx = values.shape
    dims = np.array([nx, ny, nz], dtype=np.float64)
    linear = inputs.texture_to_world[:3, :3] / dims  # world per voxel along x, y, z
    spacing = np.diag(linear)
    if not np.allclose(linear, np.diag(spacing)) or np.any(spacing <= 0):
        raise ValueError("the VTK peer takes axis-aligned volumes with positive spacing only")
    origin = (inputs.texture_to_world @ np.append(0.5 / dims, 1.0))[:3]
    image = vtkImageData()
    image.SetDimensions(nx, ny, nz)
    image.SetSpacing(*spacing)
    image.SetOrigin(*origin)
    scalars = numpy_to_vtk(np.ascontiguousarray(values, dtype=np.float32).ravel(), deep=True)
    scalars.SetName("values")
    image.GetPointData().SetScalars(scalars)
    return image


def volume_property(scene: Scene, inputs: MarchInputs) -> vtkVolumeProperty:
    """Our transfer function, reference step and sampling as a vtkVolumeProperty."""
    colour = vtkColorTransferFunction()
    opacity = vtkPiecewiseFunction()
    for value, r, g, b, alpha in scene.transfer.points:
        colour.AddRGBPoint(value, r, g, b)
        opacity.AddPoint(value, alpha)
    prop = vtkVolumeProperty()
    prop.SetColor(colour)
    prop.SetScalarOpacity(opacity)
    prop.SetScalarOpacityUnitDistance(inputs.step_mm / scene.step * scene.opacity_unit_distance)
    prop.SetInterpolationTypeToLinear()
    prop.ShadeOff()
    return prop


class VtkPeer:
    """One offscreen render window drawing the scene's volume with one VTK mapper."""

    def __init__(self, name: str, scene: Scene, inputs: MarchInputs) -> None:
        self.name = name
        camera = scene.camera
        self.width, self.height = camera.width_px, camera.height_px
        mapper = MAPPERS[name]()
        mapper.SetInputData(image_data(inputs))
        mapper.SetBlendModeToComposite()
        mapper.AutoAdjustSampleDistancesOff()
        mapper.SetSampleDistance(inputs.step_mm)
        mapper.SetImageSampleDistance(1.0)
        mapper.SetMinimumImageSampleDistance(1.0)
        mapper.SetMaximumImageSampleDistance(1.0)
        if isinstance(mapper, vtkFixedPointVolumeRayCastMapper):
            mapper.SetInteractiveSampleDistance(inputs.step_mm)
        volume = vtkVolume()
        volume.SetMapper(mapper)
        volume.SetProperty(volume_property(scene, inputs))

        self.renderer = vtkRenderer()
        self.renderer.SetBackground(0.0, 0.0, 0.0)
        self.renderer.AddVolume(volume)
        eye = camera.eye_position("cyclopean")
        vtk_camera = self.renderer.GetActiveCamera()
        vtk_camera.SetPosition(*eye)
        vtk_camera.SetFocalPoint(eye[0], eye[1], camera.screen_z_mm)
        vtk_camera.SetViewUp(0.0, 1.0, 0.0)
        fov = 2.0 * math.atan(0.5 * camera.screen_height_mm / camera.viewing_distance_mm)
        vtk_camera.SetViewAngle(math.degrees(fov))  # vertical, as VTK's view angle is by default
        reach = float(np.linalg.norm(inputs.texture_to_world[:3, :3], axis=0).sum())  # > box diagonal
        vtk_camera.SetClippingRange(max(eye[2] - reach, 1.0), eye[2] + reach)

        self.window = vtkRenderWindow()
        self.window.SetOffScreenRendering(1)
        self.window.SetMultiSamples(0)
        self.window.SetSize(self.width, self.height)
        self.window.AddRenderer(self.renderer)
        self._pixels = vtkUnsignedCharArray()

    def render(self) -> np.ndarray:
        """Render and read back: RGB uint8 (H, W, 3), row 0 at the top. Blocks until done."""
        self.window.Render()
        self.window.GetRGBACharPixelData(0, 0, self.width - 1, self.height - 1, 0, self._pixels)
        rgba = vtk_to_numpy(self._pixels).reshape(self.height, self.width, 4)
        return rgba[::-1, :, :3].copy()

    def close(self) -> None:
        """Release the window and its OpenGL context."""
        self.window.Finalize()
