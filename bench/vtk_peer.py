"""VTK reference peer for the volume-rendering benchmark.

Runs in its own process (VTK and bpy must not share one) and prints a single
JSON line with per-mapper frame timings:

    python bench/vtk_peer.py --volume phantom.npy --json params.json \
        [--frames 20] [--warmup 3] [--mappers gpu,fixed,gpu_shaded,...] [--save-png DIR]
        [--partitions X,Y,Z]

Mappers (--mappers, see VARIANTS): gpu / fixed = vtkGPUVolumeRayCastMapper /
vtkFixedPointVolumeRayCastMapper compositing unshaded; <mapper>_shaded the same
with ShadeOn (the renderer's headlight, params' shading coefficients); <mapper>_sun
shaded by params' sun (a directional scene light) instead; gpu_shadowed that with
the GPU mapper's volumetric shadows (SetVolumetricScatteringBlending,
SetGlobalIlluminationReach); gpu_labelmap / gpu_labelmap_dvr the label map of --labels as a
LabelMap mask, each label in params' colour and opacity (see LABELMAP);
<mapper>_mip / <mapper>_minip the MAXIMUM_INTENSITY / MINIMUM_INTENSITY blend
modes. --partitions splits the GPU mapper's volume texture into X*Y*Z blocks
(vtkGPUVolumeRayCastMapper.SetPartitions), VTK's way to render a volume larger
than the driver's largest 3D texture (llvmpipe refuses 2 GiB).

params.json (see bench/vtk_params_example.json):
    width, height            render size in pixels
    spacing [sx, sy, sz]     world units per voxel; voxel (0,0,0) centre at origin
    sample_distance          ray step in world units (auto adjustment disabled)
    range [lo, hi]           opacity 0 at lo -> 1 at hi, 0 above hi; grey ramp
    epsilon (optional)       width of the drop above hi, default 1e-3*(hi-lo)
    shading (optional)       {ambient, diffuse, specular, specular_power} for *_shaded, *_sun, *_shadowed
    sun (optional)           {towards [x, y, z] (world, unit: the direction to the light), intensity}:
                             the scene light of *_sun and gpu_shadowed (no headlight there)
    shadows (optional)       {scattering_blending, illumination_reach} of gpu_shadowed (default 1.0, 0.5)
    mip_gain (optional)      grey of the range's top in *_mip and *_minip, default 1
    labels (optional)        [{value, color [r, g, b], opacity}, ...] of the gpu_labelmap* variants
    labels_volume (optional) the label map .npy, as --labels (the command line's wins)
    scalar_max (optional)    top of the label functions' scalar range, default 65535
    gpu_partitions (optional) [X, Y, Z] as --partitions (the command line's wins)
    clipping_range [n, f]    camera near/far
    camera [ {eye, center, up, view_angle_deg (vertical)}, ... ]  one per frame
                             (other keys, e.g. azimuth_deg, are ignored)

Timed frame i uses camera[i % len(camera)]; a frame is Render() followed by
WaitForCompletion(), so the GPU work is inside the measurement.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

# Must be set before vtk is imported: the window class is chosen at import.
os.environ["VTK_DEFAULT_OPENGL_WINDOW"] = "vtkEGLRenderWindow"

_t_import = time.perf_counter()
import numpy as np  # noqa: E402

# The OpenGL2 modules register the factory overrides (render window, GPU
# mapper, ray-cast display helper); without them the mappers crash.
import vtkmodules.vtkRenderingOpenGL2  # noqa: E402,F401
import vtkmodules.vtkRenderingVolumeOpenGL2  # noqa: E402,F401
from vtkmodules.util import numpy_support  # noqa: E402
from vtkmodules.vtkCommonCore import VTK_UNSIGNED_CHAR, VTK_UNSIGNED_SHORT, vtkOutputWindow, vtkVersion  # noqa: E402
from vtkmodules.vtkCommonDataModel import vtkImageData, vtkPiecewiseFunction  # noqa: E402
from vtkmodules.vtkIOImage import vtkPNGWriter  # noqa: E402
from vtkmodules.vtkRenderingCore import (  # noqa: E402
    vtkCamera,
    vtkColorTransferFunction,
    vtkLight,
    vtkRenderer,
    vtkRenderWindow,
    vtkVolume,
    vtkVolumeProperty,
    vtkWindowToImageFilter,
)
from vtkmodules.vtkRenderingVolume import (  # noqa: E402
    vtkFixedPointVolumeRayCastMapper,
    vtkGPUVolumeRayCastMapper,
)

_t_import = time.perf_counter() - _t_import

MAPPERS = {
    "gpu": "vtkGPUVolumeRayCastMapper",
    "fixed": "vtkFixedPointVolumeRayCastMapper",
}

# name -> (mapper, blend mode, shaded)
VARIANTS = {}
for _kind in MAPPERS:
    VARIANTS[_kind] = (_kind, "composite", False)
    VARIANTS[f"{_kind}_shaded"] = (_kind, "composite", True)
    VARIANTS[f"{_kind}_sun"] = (_kind, "composite", True)
    VARIANTS[f"{_kind}_mip"] = (_kind, "max", False)
    VARIANTS[f"{_kind}_minip"] = (_kind, "min", False)
# the GPU mapper's volumetric shadows (vtkGPUVolumeRayCastMapper.SetVolumetricScatteringBlending,
# SetGlobalIlluminationReach): the fixed-point mapper has none
VARIANTS["gpu_shadowed"] = ("gpu", "composite", True)
# the variants lit by params' sun instead of the headlight, and the shadowed one's scattering settings
SUN_LIT = {"gpu_sun", "fixed_sun", "gpu_shadowed"}
# label-map rendering (--labels): the GPU mapper with the label map as a LabelMap mask
# (SetMaskInput + SetMaskTypeToLabelMap), each of params' labels its own colour and constant opacity
# (vtkVolumeProperty.SetLabelColor / SetLabelScalarOpacity), shaded by the headlight; what label 0 (no
# label) shows: nothing (gpu_labelmap) or the main composite ramp (gpu_labelmap_dvr)
VARIANTS["gpu_labelmap"] = ("gpu", "composite", True)
VARIANTS["gpu_labelmap_dvr"] = ("gpu", "composite", True)
LABELMAP = {"gpu_labelmap": "hidden", "gpu_labelmap_dvr": "dvr"}
SHADOWS = {"gpu_shadowed": {"scattering_blending": 1.0, "illumination_reach": 0.5}}


def load_image(path: str, spacing, dtype=np.uint16) -> vtkImageData:
    vol = np.load(path)
    if vol.ndim != 3:
        raise SystemExit(f"{path}: expected a 3-D array, got shape {vol.shape}")
    vol = vol.astype(dtype, copy=False)
    nx, ny, nz = vol.shape
    # VTK's x varies fastest; our array is [x, y, z] in C order, so hand VTK the
    # [z, y, x] C-order view (i.e. Fortran order of the original).
    flat = np.ascontiguousarray(vol.transpose(2, 1, 0)).ravel()
    img = vtkImageData()
    img.SetDimensions(nx, ny, nz)
    img.SetSpacing(*map(float, spacing))
    img.SetOrigin(0.0, 0.0, 0.0)
    arr = numpy_support.numpy_to_vtk(flat, deep=False,
                                     array_type=VTK_UNSIGNED_SHORT if dtype == np.uint16 else VTK_UNSIGNED_CHAR)
    arr.SetName("density")
    # deep=False is safe: numpy_support pins `flat` on the VTK buffer.
    img.GetPointData().SetScalars(arr)
    return img


def add_label_functions(prop: vtkVolumeProperty, params: dict, unlabelled: str) -> None:
    """params' labels ([{value, color, opacity}]) as per-label transfer functions: the label's colour
    and opacity over the whole scalar range; label 0 keeps the main functions, or none ('hidden')."""
    lo, hi = 0.0, float(params.get("scalar_max", 65535.0))
    for lb in params["labels"]:
        color, opacity = vtkColorTransferFunction(), vtkPiecewiseFunction()
        color.AddRGBPoint(lo, *lb["color"][:3])
        color.AddRGBPoint(hi, *lb["color"][:3])
        opacity.AddPoint(lo, float(lb["opacity"]))
        opacity.AddPoint(hi, float(lb["opacity"]))
        prop.SetLabelColor(int(lb["value"]), color)
        prop.SetLabelScalarOpacity(int(lb["value"]), opacity)
    if unlabelled == "hidden":
        none = vtkPiecewiseFunction()
        none.AddPoint(lo, 0.0)
        none.AddPoint(hi, 0.0)
        prop.SetScalarOpacity(none)


def make_property(params: dict, blend: str = "composite", shaded: bool = False) -> vtkVolumeProperty:
    """Composite: opacity and grey 0 -> 1 over [lo, hi], nothing above hi (MIDA's dvr style).
    MIP / MinIP: the projected value's grey rises 0 -> mip_gain over [lo, hi], opaque inside the
    range, transparent outside it (MIDA's mip / minip styles, which see only the range)."""
    lo, hi = map(float, params["range"])
    eps = float(params.get("epsilon", 1e-3 * (hi - lo)))
    opacity = vtkPiecewiseFunction()
    color = vtkColorTransferFunction()
    if blend == "composite":
        opacity.AddPoint(lo, 0.0)
        opacity.AddPoint(hi, 1.0)
        opacity.AddPoint(hi + eps, 0.0)
        top = 1.0
    else:
        opacity.AddPoint(lo - eps, 0.0)
        opacity.AddPoint(lo, 1.0)
        opacity.AddPoint(hi, 1.0)
        opacity.AddPoint(hi + eps, 0.0)
        top = float(params.get("mip_gain", 1.0))
    color.AddRGBPoint(lo, 0.0, 0.0, 0.0)
    color.AddRGBPoint(hi, top, top, top)
    prop = vtkVolumeProperty()
    prop.SetScalarOpacity(opacity)
    prop.SetColor(color)
    prop.SetScalarOpacityUnitDistance(float(min(params["spacing"])))
    prop.SetInterpolationTypeToLinear()
    if shaded:
        k = params.get("shading", {})
        prop.ShadeOn()
        prop.SetAmbient(float(k.get("ambient", 0.3)))
        prop.SetDiffuse(float(k.get("diffuse", 0.7)))
        prop.SetSpecular(float(k.get("specular", 0.2)))
        prop.SetSpecularPower(float(k.get("specular_power", 24.0)))
    else:
        prop.ShadeOff()
    return prop


def make_mapper(kind: str, sample_distance: float, blend: str = "composite"):
    if kind == "gpu":
        m = vtkGPUVolumeRayCastMapper()
        m.UseJitteringOff()
    else:
        m = vtkFixedPointVolumeRayCastMapper()
        # Without these the mapper renders at a coarser image/ray resolution.
        m.SetImageSampleDistance(1.0)
        m.SetInteractiveSampleDistance(sample_distance)
    {"composite": m.SetBlendModeToComposite, "max": m.SetBlendModeToMaximumIntensity,
     "min": m.SetBlendModeToMinimumIntensity}[blend]()
    m.SetAutoAdjustSampleDistances(0)
    m.SetLockSampleDistanceToInputSpacing(0)
    m.SetSampleDistance(sample_distance)
    return m


def add_sun(ren: vtkRenderer, params: dict) -> None:
    """params' sun as a directional scene light (the renderer then makes no headlight), shining from
    `towards` (a directional light's direction is its position less its focal point), white, with
    its intensity."""
    sun = params.get("sun")
    if not sun:
        raise SystemExit("the *_sun and *_shadowed variants need a sun in the params JSON")
    towards = np.asarray(sun["towards"], np.float64)
    light = vtkLight()
    light.SetLightTypeToSceneLight()
    light.PositionalOff()
    light.SetFocalPoint(0.0, 0.0, 0.0)
    light.SetPosition(*(towards / np.linalg.norm(towards)))
    light.SetColor(1.0, 1.0, 1.0)
    light.SetIntensity(float(sun.get("intensity", 1.0)))
    ren.AddLight(light)


def apply_camera(cam: vtkCamera, frame: dict, clip) -> None:
    cam.SetPosition(*frame["eye"])
    cam.SetFocalPoint(*frame["center"])
    cam.SetViewUp(*frame["up"])
    cam.OrthogonalizeViewUp()
    cam.SetViewAngle(float(frame["view_angle_deg"]))
    cam.SetClippingRange(*clip)


def parse_capabilities(text: str) -> dict:
    out = {}
    for line in text.splitlines():
        for key, name in (
            ("OpenGL renderer string:", "renderer"),
            ("OpenGL version string:", "gl_version"),
            ("OpenGL vendor string:", "gl_vendor"),
        ):
            if line.startswith(key):
                out[name] = line[len(key):].strip()
    return out


def grab(rw: vtkRenderWindow, png_path: str | None) -> dict:
    w2i = vtkWindowToImageFilter()
    w2i.SetInput(rw)
    w2i.SetInputBufferTypeToRGB()
    w2i.ReadFrontBufferOff()
    w2i.Update()
    img = w2i.GetOutput()
    px = numpy_support.vtk_to_numpy(img.GetPointData().GetScalars())
    if png_path:
        writer = vtkPNGWriter()
        writer.SetFileName(png_path)
        writer.SetInputConnection(w2i.GetOutputPort())
        writer.Write()
    # Cheap sanity numbers so a black or blown-out image shows up in the JSON.
    return {
        "mean": round(float(px.mean()), 3),
        "nonblack_frac": round(float((px.max(axis=1) > 0).mean()), 4),
        "saturated_frac": round(float((px.min(axis=1) >= 255).mean()), 4),
    }


def bench_mapper(variant, img, params, frames, warmup, png_dir, partitions=None, mask=None) -> dict:
    kind, blend, shaded = VARIANTS[variant]
    rw = vtkRenderWindow()
    rw.SetOffScreenRendering(1)
    rw.SetMultiSamples(0)
    rw.SetSize(int(params["width"]), int(params["height"]))
    ren = vtkRenderer()
    ren.SetBackground(0.0, 0.0, 0.0)
    # An explicit camera stops the renderer from resetting it on first render.
    cam = vtkCamera()
    ren.SetActiveCamera(cam)
    rw.AddRenderer(ren)

    mapper = make_mapper(kind, float(params["sample_distance"]), blend)
    if partitions and kind == "gpu":
        mapper.SetPartitions(*partitions)
    mapper.SetInputData(img)
    volume = vtkVolume()
    volume.SetMapper(mapper)
    volume.SetProperty(make_property(params, blend, shaded))
    ren.AddVolume(volume)
    if variant in LABELMAP:
        if mask is None or "labels" not in params:
            raise SystemExit(f"{variant} needs --labels and the params' labels")
        mapper.SetMaskInput(mask)
        mapper.SetMaskTypeToLabelMap()
        add_label_functions(volume.GetProperty(), params, LABELMAP[variant])
    if variant in SUN_LIT:
        add_sun(ren, params)
    if variant in SHADOWS:
        shadows = {**SHADOWS[variant], **params.get("shadows", {})}
        mapper.SetVolumetricScatteringBlending(float(shadows["scattering_blending"]))
        mapper.SetGlobalIlluminationReach(float(shadows["illumination_reach"]))

    cams = params["camera"]
    clip = params["clipping_range"]

    cpu = []

    def frame(i: int) -> float:
        apply_camera(cam, cams[i % len(cams)], clip)
        t0, c0 = time.perf_counter(), time.process_time()
        rw.Render()
        rw.WaitForCompletion()
        cpu.append(time.process_time() - c0)      # all the process's threads
        return time.perf_counter() - t0

    # The first frame includes shader compilation and the volume upload.
    warm = [frame(i) for i in range(warmup)]
    del cpu[:]
    times = [frame(i) for i in range(frames)]

    info = parse_capabilities(rw.ReportCapabilities())
    res = {
        "mapper": mapper.GetClassName(),
        "blend": blend,
        "shaded": shaded,
        "light": "sun" if variant in SUN_LIT else "headlight",
        **({"shadows": {"scattering_blending": mapper.GetVolumetricScatteringBlending(),
                        "illumination_reach": mapper.GetGlobalIlluminationReach()}} if variant in SHADOWS else {}),
        "frames": frames,
        "median_s": statistics.median(times),
        "min_s": min(times),
        "max_s": max(times),
        "first_frame_s": warm[0] if warm else None,
        "frame_times_s": [round(t, 6) for t in times],
        "cpu_times_s": [round(t, 6) for t in cpu],
        "cpu_median_s": statistics.median(cpu),
        "window": rw.GetClassName(),
        **info,
    }
    if kind == "gpu":
        res["partitions"] = list(partitions) if partitions else [1, 1, 1]
        res["render_supported"] = bool(mapper.IsRenderSupported(rw, volume.GetProperty()))
    else:
        res["threads"] = mapper.GetNumberOfThreads()

    # Outside the timed loop: one check frame from the first camera.
    apply_camera(cam, cams[0], clip)
    png = os.path.join(png_dir, f"vtk_{variant}.png") if png_dir else None
    res["image"] = grab(rw, png)
    if png:
        res["image"]["png"] = png

    ren.RemoveAllViewProps()
    rw.Finalize()
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--volume", required=True, help=".npy uint16 volume indexed [x, y, z]")
    ap.add_argument("--json", required=True, help="params JSON")
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--mappers", default="gpu,fixed", help="comma list of: " + ",".join(VARIANTS))
    ap.add_argument("--save-png", metavar="DIR", help="write vtk_<mapper>.png of the first camera frame")
    ap.add_argument("--labels", default=None, metavar="LABELS.npy", help="uint8 label map [x, y, z] on the "
                    "volume's voxels, the mask of the gpu_labelmap* variants")
    ap.add_argument("--partitions", default=None, metavar="X,Y,Z",
                    help="the GPU mapper's volume as X*Y*Z texture blocks (default: one texture)")
    args = ap.parse_args(argv)

    # Keep stdout for the single JSON result line.
    vtkOutputWindow.GetInstance().SetDisplayModeToAlwaysStdErr()

    with open(args.json) as f:
        params = json.load(f)
    kinds = [k.strip() for k in args.mappers.split(",") if k.strip()]
    for k in kinds:
        if k not in VARIANTS:
            ap.error(f"unknown mapper {k!r}")
    if args.save_png:
        os.makedirs(args.save_png, exist_ok=True)

    t0 = time.perf_counter()
    img = load_image(args.volume, params["spacing"])
    load_s = time.perf_counter() - t0

    partitions = ([int(v) for v in args.partitions.split(",")] if args.partitions else
                  params.get("gpu_partitions"))
    if partitions is not None and (len(partitions) != 3 or min(partitions) < 1):
        ap.error("--partitions wants three positive integers, e.g. 1,1,2")
    labels = args.labels or params.get("labels_volume")
    mask = load_image(labels, params["spacing"], np.uint8) if labels else None
    results = {k: bench_mapper(k, img, params, args.frames, args.warmup, args.save_png, partitions, mask)
               for k in kinds}
    first = next(iter(results.values()), {})
    out = {
        "peer": "vtk",
        "vtk_version": vtkVersion.GetVTKVersionFull(),
        "renderer": first.get("renderer"),
        "gl_version": first.get("gl_version"),
        "width": int(params["width"]),
        "height": int(params["height"]),
        "volume_shape": list(img.GetDimensions()),
        "sample_distance": float(params["sample_distance"]),
        "import_s": round(_t_import, 4),
        "load_s": round(load_s, 4),
        "results": results,
    }
    print(json.dumps(out), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
