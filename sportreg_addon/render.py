"""Silhouette and part-label renders in Blender, with the interface of ``core.imaging.raster.NumpyRenderer``.

Both renderers take posed world vertices (V, 3) in metres and a ``core.camera.pinhole.PinholeCamera``
and return (H, W) arrays, row 0 at the top of the image (pixel coordinates (col, row) as in
``core.camera.pinhole``): ``render_mask`` -> bool, ``render_labels`` -> int32 part index into
``body.part_names``, -1 for background. Like the numpy rasteriser they cover pixel centres with
front faces only (counter-clockwise seen from the camera; back faces culled).

* ``WorkbenchRenderer``: one mesh object per part in a dedicated scene, flat unlit OBJECT
  colours rendered by BLENDER_WORKBENCH with every setting that would alter a colour off, read
  back through a BMP in /dev/shm (``Render Result`` has no pixels in background mode).
* ``OffscreenRenderer``: the ``gpu`` module draws the triangles into a ``GPUOffScreen`` with a
  projection built from the PinholeCamera itself. In background mode ``gpu`` only works after one
  real render (an undocumented side effect), so construction does a 4x4 Workbench render first.

Part p is drawn in the colour code p + 1 spread over 24 bits (R low byte, G, B high byte); code 0
is the background, so up to 2**24 - 1 parts decode exactly from 8-bit output.
"""

import logging
import os
import tempfile

import bpy
import cv2
import gpu
import numpy as np
from mathutils import Matrix

from ..core.body.model import BodyModel
from ..core.camera.pinhole import PinholeCamera
from ..core.errors import ParameterError, SportregError
from ..core.imaging.raster import NEAR_M, NumpyRenderer
from .adapter.camera import camera_to_blender

log = logging.getLogger(__name__)

_SHM_DIR = "/dev/shm" if os.path.isdir("/dev/shm") else tempfile.gettempdir()


class RendererUnavailable(SportregError):
    """A Blender render route cannot run here (no GPU context, or flat colours not preserved)."""


def label_codes_rgb_u8(n_labels):
    """(n, 3) uint8 RGB colours of labels 0..n-1 (code = label + 1; 0 is the background)."""
    if n_labels >= 2 ** 24:
        raise ParameterError(f"`n_labels` must be below 2**24 to fit in 8-bit RGB, got {n_labels}.")
    code = np.arange(1, n_labels + 1, dtype=np.int64)
    return np.stack([code & 255, (code >> 8) & 255, code >> 16], axis=1).astype(np.uint8)


def decode_labels(rgb_u8, n_labels):
    """(H, W, >=3) uint8 RGB -> (H, W) int32 label, -1 for background; refuses unknown colours."""
    rgb = rgb_u8[..., :3].astype(np.int32)
    labels = (rgb[..., 0] | (rgb[..., 1] << 8) | (rgb[..., 2] << 16)) - 1
    if labels.size and labels.max() >= n_labels:
        # A colour no part has: colour management, dithering or anti-aliasing touched the output.
        raise RendererUnavailable(f"render produced colour code {labels.max() + 1} but only {n_labels} parts "
                                  "exist; flat colours were not preserved.")
    return labels


def _check_vertices(body, posed_vertices_m):
    v = np.asarray(posed_vertices_m, dtype=float)
    if v.shape != body.vertices_local_m.shape:
        raise ParameterError(f"`posed_vertices_m` must be {body.vertices_local_m.shape} for body "
                             f"'{body.name}', got {v.shape}.")
    return v


def _depth_range_m(vertices_world_m, camera):
    """(near, far) clip distances that keep every vertex in front of the near plane inside."""
    depth = camera.world_to_camera(vertices_world_m)[:, 2]
    front = depth[depth > NEAR_M]
    if not len(front):
        return NEAR_M, 1.0
    return max(0.5 * float(front.min()), NEAR_M), 2.0 * float(front.max()) + 1e-3


def _new_scene(name):
    scene = bpy.data.scenes.new(name)
    scene.render.engine = "BLENDER_WORKBENCH"
    return scene


def _configure_flat_workbench(scene):
    """Every setting that would change a flat colour, off (see docs/blender-notes.md)."""
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.display.render_aa = "OFF"
    shading = scene.display.shading
    shading.light = "FLAT"
    shading.color_type = "OBJECT"
    shading.show_object_outline = False
    shading.show_cavity = False
    shading.show_shadows = False
    shading.show_specular_highlight = False
    shading.show_xray = False
    shading.use_dof = False
    # Cull back faces as the numpy rasteriser does.
    shading.show_backface_culling = True
    r = scene.render
    r.filter_size = 0.0
    r.dither_intensity = 0.0
    r.film_transparent = True
    r.use_compositing = False
    r.use_sequencer = False
    r.resolution_percentage = 100
    r.image_settings.file_format = "BMP"
    r.image_settings.color_mode = "RGB"
    # Raw: the object colour value * 255 is the output byte (no view transform, no look, no curve).
    vs = scene.view_settings
    vs.view_transform = "Raw"
    vs.look = "None"
    vs.exposure = 0.0
    vs.gamma = 1.0
    vs.use_curve_mapping = False


def _workbench_render(scene):
    bpy.ops.render.render(scene=scene.name)


class WorkbenchRenderer:
    """Part-coloured Workbench renders of one BodyModel (see the module docstring).

    ``scene``: render into this scene (its render settings and camera are overwritten and its other
    objects render too); default a new dedicated scene, removed by :meth:`close`. Triangles reaching
    behind the camera are clipped by Blender where the numpy rasteriser drops them.
    """

    def __init__(self, body, scene=None):
        self.body = body
        self._own_scene = scene is None
        self.scene = _new_scene("sportreg_render") if scene is None else scene
        _configure_flat_workbench(self.scene)
        self.collection = bpy.data.collections.new("sportreg_render_parts")
        self.scene.collection.children.link(self.collection)
        self.camera_object = bpy.data.objects.new("sportreg_render_camera", bpy.data.cameras.new("sportreg_render"))
        self.collection.objects.link(self.camera_object)
        self.scene.camera = self.camera_object
        colours = label_codes_rgb_u8(body.n_parts) / 255.0
        self._part_vertex_index = []
        self._meshes = []
        self._objects = []
        for p, name in enumerate(body.part_names):
            local, tris = body.part_vertices(p)
            mesh = bpy.data.meshes.new(f"sportreg_render.{name}")
            mesh.from_pydata(local.tolist(), [], tris.tolist())
            mesh.update()
            ob = bpy.data.objects.new(f"sportreg_render.{name}", mesh)
            ob.color = (*colours[p], 1.0)
            self.collection.objects.link(ob)
            self._part_vertex_index.append(np.nonzero(body.vertex_part == p)[0])
            self._meshes.append(mesh)
            self._objects.append(ob)
        self._bmp_path = os.path.join(_SHM_DIR, f"sportreg_render_{os.getpid()}_{id(self)}.bmp")
        self._closed = False

    def render_labels(self, posed_vertices_m, camera):
        """(H, W) int32 part index, -1 for background."""
        v = _check_vertices(self.body, posed_vertices_m).astype(np.float32)
        camera_to_blender(camera, self.camera_object, self.scene)
        near_m, far_m = _depth_range_m(v, camera)
        self.camera_object.data.clip_start = near_m
        self.camera_object.data.clip_end = far_m
        for mesh, sel in zip(self._meshes, self._part_vertex_index):
            mesh.vertices.foreach_set("co", v[sel].ravel())
            mesh.update()
        _workbench_render(self.scene)
        bpy.data.images["Render Result"].save_render(self._bmp_path, scene=self.scene)
        bgr = cv2.imread(self._bmp_path, cv2.IMREAD_COLOR)
        if bgr is None or bgr.shape[:2] != (camera.height_px, camera.width_px):
            raise RendererUnavailable(f"Workbench render could not be read back from {self._bmp_path}.")
        return decode_labels(bgr[..., ::-1], self.body.n_parts)

    def render_mask(self, posed_vertices_m, camera):
        """(H, W) bool silhouette."""
        return self.render_labels(posed_vertices_m, camera) >= 0

    def close(self):
        """Remove every datablock this renderer created (and its scene if it made one)."""
        if self._closed:
            return
        self._closed = True
        for ob in self._objects + [self.camera_object]:
            data = ob.data
            bpy.data.objects.remove(ob)
            if data.users == 0:
                (bpy.data.cameras if isinstance(data, bpy.types.Camera) else bpy.data.meshes).remove(data)
        self._objects, self._meshes = [], []
        bpy.data.collections.remove(self.collection)
        if self._own_scene:
            bpy.data.scenes.remove(self.scene)
        if os.path.exists(self._bmp_path):
            os.remove(self._bmp_path)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _gpu_works():
    try:
        gpu.types.GPUOffScreen(4, 4).free()
        return True
    except SystemError:  # "GPU functions for drawing are not available in background mode"
        return False


def ensure_gpu_context():
    """Make the ``gpu`` module usable in background mode by one 4x4 Workbench render if needed."""
    if _gpu_works():
        return
    scene = _new_scene("sportreg_gpu_init")
    cam = bpy.data.cameras.new("sportreg_gpu_init")
    ob = bpy.data.objects.new("sportreg_gpu_init", cam)
    scene.collection.objects.link(ob)
    scene.camera = ob
    scene.render.resolution_x = scene.render.resolution_y = 4
    scene.render.resolution_percentage = 100
    try:
        _workbench_render(scene)
    finally:
        bpy.data.objects.remove(ob)
        bpy.data.cameras.remove(cam)
        bpy.data.scenes.remove(scene)
    if not _gpu_works():
        raise RendererUnavailable("the gpu module stays unavailable after a Workbench render.")


def opengl_projection(camera, near_m, far_m):
    """4x4 OpenGL clip-from-camera matrix for OpenCV camera coordinates (x right, y down, z forward).

    NDC x = 2 col / W - 1, y = 1 - 2 row / H (so window row 0 is the image's bottom row), z in
    [-1, 1] from ``near_m`` to ``far_m``; w = depth. Counter-clockwise triangles in the camera's
    view stay counter-clockwise in window coordinates, GL's default front face.
    """
    w, h = camera.width_px, camera.height_px
    a = (far_m + near_m) / (far_m - near_m)
    b = -2.0 * far_m * near_m / (far_m - near_m)
    return np.array([[2.0 * camera.fx_px / w, 0.0, 2.0 * camera.cx_px / w - 1.0, 0.0],
                     [0.0, -2.0 * camera.fy_px / h, 1.0 - 2.0 * camera.cy_px / h, 0.0],
                     [0.0, 0.0, a, b],
                     [0.0, 0.0, 1.0, 0.0]])


class OffscreenRenderer:
    """Part-coloured renders of one BodyModel through ``gpu.types.GPUOffScreen`` (module docstring).

    All triangles go into one batch with a flat per-vertex colour (every triangle's vertices belong
    to one part); depth test LESS_EQUAL against the offscreen's depth buffer, back faces culled.
    ``scene`` is unused (the gpu route needs no scene); it is accepted for the common interface.
    """

    def __init__(self, body, scene=None):
        ensure_gpu_context()
        self.body = body
        self._shader = gpu.shader.from_builtin("FLAT_COLOR")
        self._pos_format = gpu.types.GPUVertFormat()
        self._pos_format.attr_add(id="pos", comp_type="F32", len=3, fetch_mode="FLOAT")
        colour_format = gpu.types.GPUVertFormat()
        colour_format.attr_add(id="color", comp_type="F32", len=4, fetch_mode="FLOAT")
        rgba = np.ones((body.n_parts, 4), np.float32)
        rgba[:, :3] = label_codes_rgb_u8(body.n_parts) / np.float32(255.0)
        n_verts = len(body.vertices_local_m)
        # Colours never change: upload them once (labels, and all-white for masks).
        self._colours = {}
        for key, values in (("labels", rgba[body.vertex_part]), ("mask", np.ones((n_verts, 4), np.float32))):
            self._colours[key] = gpu.types.GPUVertBuf(colour_format, n_verts)
            self._colours[key].attr_fill("color", np.ascontiguousarray(values))
        self._indices = gpu.types.GPUIndexBuf(type="TRIS", seq=np.ascontiguousarray(body.triangles, np.int32))
        self._targets = {}  # (W, H) -> (GPUOffScreen, read-back Buffer)

    def _target(self, width_px, height_px):
        key = (width_px, height_px)
        if key not in self._targets:
            self._targets[key] = (gpu.types.GPUOffScreen(width_px, height_px),
                                  gpu.types.Buffer("UBYTE", width_px * height_px * 4))
        return self._targets[key]

    def _draw(self, posed_vertices_m, camera, colours, depth_test):
        """(H, W, 4) uint8 image, top row first."""
        v = _check_vertices(self.body, posed_vertices_m)
        if camera.has_distortion:
            raise ParameterError("`camera` has lens distortion, which the GPU route cannot render; "
                                 "undistort the video and use the undistorted camera.")
        # Camera coordinates in float64 first: float32 world coordinates far from the origin would
        # move edges by more than the numpy rasteriser's rounding.
        xc = camera.world_to_camera(v)
        near_m, far_m = _depth_range_m(v, camera)
        indices = self._indices
        in_front = xc[:, 2] > NEAR_M
        if not in_front.all():
            # As the numpy rasteriser: drop triangles reaching behind NEAR_M rather than clipping them.
            keep = in_front[self.body.triangles].all(axis=1)
            if not keep.any():
                return np.zeros((camera.height_px, camera.width_px, 4), np.uint8)
            indices = gpu.types.GPUIndexBuf(type="TRIS", seq=np.ascontiguousarray(self.body.triangles[keep]))
        proj = Matrix(opengl_projection(camera, near_m, far_m).tolist())
        vbo = gpu.types.GPUVertBuf(self._pos_format, len(xc))
        vbo.attr_fill("pos", np.ascontiguousarray(xc, np.float32))
        batch = gpu.types.GPUBatch(type="TRIS", buf=vbo, elem=indices)
        batch.vertbuf_add(self._colours[colours])
        w, h = camera.width_px, camera.height_px
        offscreen, buf = self._target(w, h)
        with offscreen.bind():
            fb = gpu.state.active_framebuffer_get()
            fb.clear(color=(0.0, 0.0, 0.0, 0.0), depth=1.0)
            gpu.state.face_culling_set("BACK")
            gpu.state.front_facing_set(False)
            gpu.state.depth_test_set("LESS_EQUAL" if depth_test else "NONE")
            gpu.state.depth_mask_set(depth_test)
            gpu.state.blend_set("NONE")
            with gpu.matrix.push_pop(), gpu.matrix.push_pop_projection():
                gpu.matrix.load_matrix(Matrix.Identity(4))
                gpu.matrix.load_projection_matrix(proj)
                batch.draw(self._shader)
            fb.read_color(0, 0, w, h, 4, 0, "UBYTE", data=buf)
            gpu.state.face_culling_set("NONE")
            gpu.state.depth_test_set("NONE")
            gpu.state.depth_mask_set(False)
        # Window row 0 is the bottom of the image.
        return np.frombuffer(buf, dtype=np.uint8).reshape(h, w, 4)[::-1]

    def render_labels(self, posed_vertices_m, camera):
        """(H, W) int32 part index, -1 for background."""
        return decode_labels(self._draw(posed_vertices_m, camera, "labels", True), self.body.n_parts)

    def render_mask(self, posed_vertices_m, camera):
        """(H, W) bool silhouette (one colour, no depth test needed)."""
        return self._draw(posed_vertices_m, camera, "mask", False)[..., 0] > 0

    def close(self):
        for offscreen, _ in self._targets.values():
            offscreen.free()
        self._targets = {}

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _self_check(renderer_cls):
    """Render one known triangle with ``renderer_cls`` and compare with the numpy rasteriser."""
    cam = PinholeCamera(10.0, 10.0, 8.0, 6.0, np.eye(3), [0.0, 0.0, 0.0], 16, 12)
    # Corners at pixel coordinates (1.3, 1.2), (2.1, 10.7), (14.6, 3.3), depth 2 m, CCW seen by the camera;
    # no pixel centre lies on an edge.
    colrow = np.array([[1.3, 1.2], [2.1, 10.7], [14.6, 3.3]])
    verts = np.column_stack([(colrow - [8.0, 6.0]) / 10.0 * 2.0, np.full(3, 2.0)])
    tri = BodyModel(("check",), [0], verts, [0, 0, 0], [[0, 1, 2]], [0], name="self-check")
    with renderer_cls(tri) as r:
        return bool(np.array_equal(r.render_labels(verts, cam), NumpyRenderer(tri).render_labels(verts, cam)))


def make_renderer(body, prefer="offscreen", scene=None):
    """The preferred Blender renderer if it works here, else Workbench (the reason is logged)."""
    if prefer not in ("offscreen", "workbench"):
        raise ParameterError(f"`prefer` must be 'offscreen' or 'workbench', got {prefer!r}.")
    if prefer == "offscreen":
        try:
            if _self_check(OffscreenRenderer):
                return OffscreenRenderer(body, scene)
            log.warning("offscreen renderer disagrees with the numpy rasteriser on a test triangle; "
                        "using Workbench")
        except (RendererUnavailable, SystemError, RuntimeError) as exc:
            log.warning("offscreen renderer unavailable (%s); using Workbench", exc)
    return WorkbenchRenderer(body, scene)


def render_labels_in_blender(body, posed_vertices_m, camera, prefer="offscreen"):
    """One-off (H, W) int32 label render; build a renderer yourself for repeated calls."""
    with make_renderer(body, prefer) as renderer:
        return renderer.render_labels(posed_vertices_m, camera)
