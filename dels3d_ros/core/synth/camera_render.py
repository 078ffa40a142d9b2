"""Camera images and ground-truth labels of SynthTown: lit, procedurally textured meshes rasterised
with OpenGL (EGL), then blur and sensor noise. The label image comes from the same rasterisation,
so every pixel's class is exact; pixels that see nothing are sky."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import moderngl
import numpy as np

from ..camera import PinholeCamera
from ..geometry import Pose
from ..labels import DEFAULT_TABLE
from ..render.gl import create_context, gl_projection
from .mesh import Mesh

SKY = DEFAULT_TABLE.by_name("sky").id

_VERTEX = """
#version 330
uniform mat4 mvp;
in vec3 in_pos; in vec3 in_normal; in vec3 in_color; in float in_label; in float in_pattern;
out vec3 v_world; out vec3 v_normal; out vec3 v_color; flat out float v_label; flat out float v_pattern;
void main() {
    v_world = in_pos; v_normal = in_normal; v_color = in_color; v_label = in_label; v_pattern = in_pattern;
    gl_Position = mvp * vec4(in_pos, 1.0);
}
"""

_FRAGMENT = """
#version 330
uniform vec3 sun_dir; uniform vec3 sun_color; uniform vec3 ambient; uniform vec3 sky; uniform vec3 cam_pos;
in vec3 v_world; in vec3 v_normal; in vec3 v_color; flat in float v_label; flat in float v_pattern;
layout(location = 0) out vec4 f_color;
layout(location = 1) out uint f_label;
float hash(vec3 p) { return fract(sin(dot(p, vec3(127.1, 311.7, 74.7))) * 43758.5453); }
float noise(vec3 p) {
    vec3 i = floor(p), f = fract(p);
    f = f * f * (3.0 - 2.0 * f);
    return mix(mix(mix(hash(i), hash(i + vec3(1,0,0)), f.x),
                   mix(hash(i + vec3(0,1,0)), hash(i + vec3(1,1,0)), f.x), f.y),
               mix(mix(hash(i + vec3(0,0,1)), hash(i + vec3(1,0,1)), f.x),
                   mix(hash(i + vec3(0,1,1)), hash(i + vec3(1,1,1)), f.x), f.y), f.z);
}
void main() {
    vec3 n = normalize(v_normal);
    vec3 view = normalize(cam_pos - v_world);
    if (dot(n, view) < 0.0) n = -n;
    vec3 base = v_color;
    int pattern = int(v_pattern + 0.5);
    if (pattern == 1) base *= 0.8 + 0.35 * noise(v_world * 6.0) + 0.1 * noise(v_world * 0.3);       // asphalt
    else if (pattern == 2) {                                                                          // paving
        vec2 g = abs(fract(v_world.xy * 2.0) - 0.5);
        base *= (max(g.x, g.y) > 0.46 ? 0.75 : 1.0) * (0.9 + 0.2 * noise(v_world * 3.0));
    } else if (pattern == 3) {                                                                        // facade
        float band = abs(fract(v_world.z / 3.0) - 0.5) > 0.47 ? 0.8 : 1.0;
        base *= band * (0.85 + 0.3 * noise(v_world * vec3(8.0, 8.0, 16.0)));
    } else if (pattern == 4) {                                                                        // glass
        float fresnel = pow(1.0 - abs(dot(n, view)), 3.0);
        base = mix(base, sky, 0.35 + 0.6 * fresnel);
    } else if (pattern == 5) base *= 0.6 + 0.8 * noise(v_world * 2.5);                                // foliage
    float lambert = max(dot(n, sun_dir), 0.0);
    vec3 c = base * (ambient + sun_color * lambert);
    if (pattern == 4) c += sun_color * pow(max(dot(reflect(-sun_dir, n), view), 0.0), 40.0);
    float d = length(v_world - cam_pos);
    c = mix(c, sky, 1.0 - exp(-d / 450.0));
    f_color = vec4(c, 1.0);
    f_label = uint(v_label + 0.5);
}
"""


@dataclass(frozen=True)
class Lighting:
    """One round's light: sun direction (towards the sun) and colour, ambient and sky colours."""

    sun_dir: tuple[float, float, float]
    sun_color: tuple[float, float, float]
    ambient: tuple[float, float, float]
    sky_top: tuple[float, float, float]
    sky_horizon: tuple[float, float, float]
    blur_sigma: float = 0.7
    noise_sigma: float = 2.0     # grey levels

    @classmethod
    def random(cls, rng: np.random.Generator) -> Lighting:
        elevation = rng.uniform(np.deg2rad(15), np.deg2rad(70))
        azimuth = rng.uniform(0, 2 * np.pi)
        warm = rng.uniform(0, 1)
        sun = np.array([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)])
        overcast = rng.uniform(0, 0.6)
        sun_color = (1 - overcast) * np.array([1.0, 0.93 - 0.15 * warm, 0.85 - 0.3 * warm])
        ambient = np.array([0.35, 0.38, 0.45]) + overcast * 0.35
        top = np.array([0.35, 0.55, 0.85]) * (1 - overcast) + overcast * np.array([0.7, 0.72, 0.75])
        horizon = np.array([0.75, 0.82, 0.9]) * (1 - 0.3 * warm) + 0.3 * warm * np.array([0.95, 0.75, 0.55])
        def f(v) -> tuple[float, float, float]:
            return tuple(round(float(x), 4) for x in v)

        return cls(f(sun), f(sun_color), f(ambient), f(top), f(horizon),
                   float(rng.uniform(0.5, 1.1)), float(rng.uniform(1.0, 3.0)))


def vertex_data(mesh: Mesh) -> np.ndarray:
    """Flat-shaded interleaved vertices: position, normal, colour, label, pattern (11 float32)."""
    tri = mesh.vertices[mesh.triangles]                       # (T, 3, 3)
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    per_tri = np.c_[normal, mesh.colors, mesh.labels.astype(np.float32), mesh.patterns.astype(np.float32)]
    data = np.concatenate([tri, np.repeat(per_tri[:, None, :], 3, axis=1)], axis=2)
    return np.ascontiguousarray(data.reshape(-1, 11), dtype=np.float32)


_LAYOUT = ("3f 3f 3f 1f 1f", "in_pos", "in_normal", "in_color", "in_label", "in_pattern")


class CameraRenderer:
    """Renders RGB + labels of a static mesh plus per-frame movers; the static mesh is uploaded once."""

    def __init__(self, static: Mesh, camera: PinholeCamera, ctx: moderngl.Context | None = None) -> None:
        self.ctx = ctx or create_context()
        self.camera = camera
        self.prog = self.ctx.program(vertex_shader=_VERTEX, fragment_shader=_FRAGMENT)
        self.static_vao = self._vao(vertex_data(static))
        size = (camera.width, camera.height)
        self.color = self.ctx.texture(size, 4, dtype="f1")
        self.labels = self.ctx.texture(size, 1, dtype="u1")
        self.depth = self.ctx.depth_renderbuffer(size)
        self.fbo = self.ctx.framebuffer([self.color, self.labels], self.depth)
        self.proj = gl_projection(camera, near=0.3, far=500.0)

    def _vao(self, data: np.ndarray) -> moderngl.VertexArray:
        return self.ctx.vertex_array(self.prog, [(self.ctx.buffer(data.tobytes()), *_LAYOUT)])

    def render(self, camera_to_map: Pose, movers: Mesh, light: Lighting,
               rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """(H, W, 3) uint8 RGB and (H, W) uint8 labels seen from a camera-to-map pose."""
        mvp = (self.proj @ camera_to_map.inverse().as_matrix()).astype(np.float32)
        self.prog["mvp"].write(mvp.T.tobytes())
        for name in ("sun_dir", "sun_color", "ambient"):
            self.prog[name].value = tuple(float(v) for v in getattr(light, name))
        self.prog["sky"].value = tuple(float(v) for v in light.sky_horizon)
        self.prog["cam_pos"].value = tuple(float(v) for v in camera_to_map.t)
        self.fbo.use()
        self.fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        self.ctx.enable(moderngl.DEPTH_TEST)
        self.static_vao.render(moderngl.TRIANGLES)
        if len(movers.triangles):
            vao = self._vao(vertex_data(movers))
            vao.render(moderngl.TRIANGLES)
            vao.release()
        h, w = self.camera.height, self.camera.width
        rgb = np.frombuffer(self.fbo.read(components=3, attachment=0), np.uint8).reshape(h, w, 3)
        labels = np.frombuffer(self.fbo.read(components=1, attachment=1, dtype="u1"), np.uint8).reshape(h, w).copy()
        sky = labels == 0
        labels[sky] = SKY
        return self._finish(rgb, sky, light, rng), labels

    def _finish(self, rgb: np.ndarray, sky: np.ndarray, light: Lighting, rng: np.random.Generator) -> np.ndarray:
        h = self.camera.height
        t = (np.arange(h, dtype=np.float32) / h)[:, None, None]
        gradient = (1 - t) * np.float32(light.sky_top) + t * np.float32(light.sky_horizon)
        img = rgb.astype(np.float32)
        img[sky] = np.broadcast_to(gradient * 255.0, img.shape)[sky]
        img = cv2.GaussianBlur(img, (0, 0), light.blur_sigma)
        img += rng.normal(0.0, light.noise_sigma, img.shape).astype(np.float32)
        return np.clip(img, 0, 255).astype(np.uint8)

    def release(self) -> None:
        self.fbo.release()
        self.ctx.release()
