"""Ray-cast rendering on the CPU (Open3D ``RaycastingScene``): RGB, exact depth, labels, sensor inputs.

Shading is Lambertian in linear light with an ambient term and two lights: a directional key
light (a window) that casts ray-traced shadows and a ceiling lamp (point light). Textures come
from image maps (UVs) or procedural patterns mapped triplanar in each surface's own frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import open3d as o3d

from ..camera import Camera
from ..geometry import pixel_ray_lengths, pixel_rays
from ..transforms import apply_T, inv_T
from .surfaces import Surface
from .textures import triplanar_lookup

#: Threads Open3D may use per ray cast (0 = all cores); the benchmark sets 1 to measure per-core time.
RAYCAST_THREADS = 0


@dataclass(frozen=True)
class LightingConfig:
    """Lights in the world frame (z up); intensities are linear-light multipliers of albedo."""

    ambient: float = 0.28
    """Uniform ambient light (indirect bounce stand-in)."""
    key_direction_world: tuple[float, float, float] = (-0.45, 0.35, -0.82)
    """Direction the key light travels (from a high window, downwards), unit-less; normalised on use."""
    key_intensity: float = 0.8
    fill_position_world_m: tuple[float, float, float] = (0.9, -0.6, 2.55)
    """The ceiling lamp, m."""
    fill_intensity: float = 0.55
    fill_falloff_m: float = 2.0
    """Distance at which the lamp's light has fallen to half, m (1 / (1 + (d / falloff)^2))."""
    shadows: bool = True
    rgb_noise_std: float = 0.01
    """Camera sensor noise, standard deviation in sRGB units (0-1)."""
    shadow_offset_m: float = 0.002
    """Shadow rays start this far off the surface to avoid self-hits, m."""


LIGHTING_PRESETS: dict[str, dict[str, object]] = {
    "default": {},
    "dim": {"ambient": 0.12, "key_intensity": 0.35, "fill_intensity": 0.3, "rgb_noise_std": 0.025},
    "side": {"ambient": 0.15, "key_direction_world": (0.1, -0.95, -0.3), "key_intensity": 1.1, "fill_intensity": 0.2},
    "bright": {"ambient": 0.45, "key_intensity": 1.0, "fill_intensity": 0.8},
}
"""Named variations of ``LightingConfig`` (``synth --lighting``): a dim room with more sensor noise, a low
side light with hard shadows, a bright room. For choosing methods on more than one lighting."""


def lighting_preset(name: str) -> LightingConfig:
    """The ``LightingConfig`` of a ``LIGHTING_PRESETS`` name (ValueError for an unknown one)."""
    if name not in LIGHTING_PRESETS:
        raise ValueError(f"lighting: expected one of {tuple(LIGHTING_PRESETS)}, got {name!r}")
    return LightingConfig(**LIGHTING_PRESETS[name])


@dataclass(frozen=True, eq=False)
class Placed:
    """A surface posed in the world: ``T_world_surface`` (4, 4)."""

    surface: Surface
    T_world_surface: np.ndarray


@dataclass(frozen=True, eq=False)
class Render:
    """One rendered view (all (H, W) unless noted).

    Attributes:
        rgb: (H, W, 3) uint8 sRGB.
        depth_m: float32 exact z-depth, metres; NaN where no surface was hit.
        label: uint8 0 background, 1 robot, 2 object (from geometry ids).
        surface_index: int32 index into the placed list, -1 for no hit.
        incidence_rad: float32 angle between camera ray and surface normal.
        projector_visible: bool, the pattern projector (``baseline_m`` along camera +x) sees the point.
        albedo_luma: float32 albedo luminance 0-1 (for IR absorption).
        shiny: bool specular surface (``Material.shiny``), or None where no placed surface has one.
    """

    rgb: np.ndarray
    depth_m: np.ndarray
    label: np.ndarray
    surface_index: np.ndarray
    incidence_rad: np.ndarray
    projector_visible: np.ndarray
    albedo_luma: np.ndarray
    shiny: np.ndarray | None = None


def build_scene(placed: list[Placed]) -> o3d.t.geometry.RaycastingScene:
    """A raycasting scene of the placed surfaces; geometry id i is ``placed[i]``."""
    scene = o3d.t.geometry.RaycastingScene(nthreads=RAYCAST_THREADS)
    for item in placed:
        vertices = apply_T(item.T_world_surface, item.surface.vertices).astype(np.float32)
        scene.add_triangles(o3d.core.Tensor.from_numpy(vertices),
                            o3d.core.Tensor.from_numpy(np.ascontiguousarray(item.surface.faces, dtype=np.uint32)))
    return scene


def render(
    placed: list[Placed],
    camera: Camera,
    T_world_camera: np.ndarray,
    rng: np.random.Generator,
    lighting: LightingConfig = LightingConfig(),
    baseline_m: float = 0.075,
) -> Render:
    """Renders ``placed`` from a camera at ``T_world_camera`` (OpenCV optical frame)."""
    H, W = camera.height, camera.width
    scene = build_scene(placed)
    hit = _cast(scene, camera, T_world_camera)
    idx = np.flatnonzero(hit["valid"])
    if len(idx) == H * W:  # every ray hit (the room encloses the scene): views instead of copies
        idx = slice(None)
    g, p = hit["gid"][idx], hit["prim"][idx]
    t = hit["t"][idx]
    directions = hit["directions"][idx]
    points = T_world_camera[:3, 3].astype(np.float32) + directions * t[:, None]
    normals = hit["normals"][idx]
    facing = np.einsum("ij,ij->i", normals, directions) / hit["ray_length"][idx]
    normals *= np.where(facing > 0, -1.0, 1.0).astype(np.float32)[:, None]  # shade the side the camera sees

    albedo = _albedo(placed, g, p, hit["uvs"][idx], points, normals)

    # Lambertian shading in linear light; sRGB = albedo * shade^(1/2.2) since (a^2.2 * s)^(1/2.2) = a * s^(1/2.2).
    key_dir = np.asarray(lighting.key_direction_world, dtype=np.float32)
    key_dir /= np.linalg.norm(key_dir)
    key = np.clip(-(normals @ key_dir), 0.0, None)
    if lighting.shadows:
        lit = np.flatnonzero(key > 0)
        shadow_rays = np.empty((len(lit), 6), np.float32)
        np.multiply(normals[lit], np.float32(lighting.shadow_offset_m), out=shadow_rays[:, :3])
        shadow_rays[:, :3] += points[lit]
        shadow_rays[:, 3:] = -key_dir
        occluded = scene.test_occlusions(o3d.core.Tensor.from_numpy(shadow_rays), nthreads=RAYCAST_THREADS).numpy()
        key[lit[occluded]] = 0.0
    to_lamp = np.asarray(lighting.fill_position_world_m, dtype=np.float32) - points
    distance = np.sqrt(np.einsum("ij,ij->i", to_lamp, to_lamp))
    fill = np.clip(np.einsum("ij,ij->i", normals, to_lamp) / distance, 0.0, None)
    fill /= 1 + (distance / np.float32(lighting.fill_falloff_m)) ** 2
    shade = (np.float32(lighting.ambient) + np.float32(lighting.key_intensity) * key
             + np.float32(lighting.fill_intensity) * fill)
    srgb = albedo * (shade ** np.float32(1 / 2.2))[:, None]
    rgb = np.zeros((H * W, 3), np.uint8)
    rgb[idx] = np.clip(srgb * 255.0 + 0.5, 0, 255).astype(np.uint8)
    rgb = _add_sensor_noise(rgb.reshape(H, W, 3), lighting.rgb_noise_std, rng)

    labels = np.array([item.surface.label for item in placed], dtype=np.uint8)
    label = np.zeros(H * W, np.uint8)
    label[idx] = labels[g]
    surface_index = np.full(H * W, -1, np.int32)
    surface_index[idx] = g
    depth = np.full(H * W, np.nan, np.float32)
    depth[idx] = t
    incidence = np.full(H * W, np.pi / 2, np.float32)
    incidence[idx] = np.arccos(np.clip(np.abs(facing), 0.0, 1.0))
    luma = np.zeros(H * W, np.float32)
    luma[idx] = albedo @ np.array([0.2126, 0.7152, 0.0722], np.float32)
    depth = depth.reshape(H, W)
    return Render(rgb, depth, label.reshape(H, W), surface_index.reshape(H, W),
                  incidence.reshape(H, W), projector_visibility(depth, camera.fx, baseline_m), luma.reshape(H, W),
                  _shiny(placed, g, p, idx, H, W))


def _shiny(placed: list[Placed], g: np.ndarray, p: np.ndarray, idx, height: int, width: int) -> np.ndarray | None:
    """(H, W) bool the hits ``g`` (surface), ``p`` (face) at pixels ``idx`` on specular faces; None where no placed
    surface has one."""
    if all(item.surface.face_shiny is None for item in placed):
        return None
    face_shiny = np.concatenate([item.surface.face_shiny if item.surface.face_shiny is not None
                                 else np.zeros(item.surface.n_faces, bool) for item in placed])
    offsets = np.cumsum([0] + [item.surface.n_faces for item in placed])
    shiny = np.zeros(height * width, bool)
    shiny[idx] = face_shiny[offsets[g] + p]
    return shiny.reshape(height, width)


def _add_sensor_noise(rgb: np.ndarray, std: float, rng: np.random.Generator) -> np.ndarray:
    """``rgb`` (H, W, 3) uint8 plus Gaussian noise of ``std`` (sRGB 0-1 units).

    The noise is a random crop of a bank drawn once per size (twice the image each way): per
    frame only two random offsets are drawn, 10x cheaper than fresh samples and, at ~1 % noise,
    indistinguishable from them.
    """
    if std <= 0:
        return rgb
    H, W = rgb.shape[:2]
    bank = _noise_bank(H, W, float(std) * 255.0)
    dy, dx = int(rng.integers(0, H)), int(rng.integers(0, W))
    noisy = rgb.astype(np.int16) + bank[dy:dy + H, dx:dx + W]
    return np.clip(noisy, 0, 255).astype(np.uint8)


@lru_cache(maxsize=4)
def _noise_bank(height: int, width: int, std_dn: float) -> np.ndarray:
    noise = np.random.default_rng(7).standard_normal((2 * height, 2 * width, 3), dtype=np.float32) * np.float32(std_dn)
    return np.rint(noise).astype(np.int16)


def projector_visibility(depth_m: np.ndarray, focal_px: float, baseline_m: float) -> np.ndarray:
    """(H, W) bool: the pattern projector, ``baseline_m`` along the camera's +x, sees the surface at each pixel.

    With the baseline along x, image rows are epipolar lines. A pixel at depth z appears in the
    projector at column u_p = u - f b / z; a surface to its right (in the image) whose u_p is not
    larger lies between it and the projector, so the pixel is in the projector's shadow. One
    running minimum per row from the right finds them (occluders outside the view are ignored).
    """
    height, width = depth_m.shape
    u = np.arange(width, dtype=np.float32)[None, :]
    u_projector = np.where(np.isfinite(depth_m), u - focal_px * baseline_m / depth_m, np.inf)
    # Minimum of u_p over strictly larger u, per row.
    right_min = np.minimum.accumulate(u_projector[:, ::-1], axis=1)[:, ::-1]
    right_min = np.concatenate([right_min[:, 1:], np.full((height, 1), np.inf, np.float32)], axis=1)
    return np.isfinite(depth_m) & (right_min > u_projector - 0.5)


def _cast(scene: o3d.t.geometry.RaycastingScene, camera: Camera, T_world_camera: np.ndarray) -> dict:
    rays_camera = pixel_rays(camera).reshape(-1, 3)
    directions = rays_camera @ T_world_camera[:3, :3].T.astype(np.float32)
    rays = np.empty((len(rays_camera), 6), np.float32)
    rays[:, :3] = T_world_camera[:3, 3]
    rays[:, 3:] = directions
    result = scene.cast_rays(o3d.core.Tensor.from_numpy(rays), nthreads=RAYCAST_THREADS)  # zero-copy
    t = result["t_hit"].numpy()
    return {
        "t": t,  # rays have z = 1 in the camera frame, so t is z-depth
        "valid": np.isfinite(t),
        "gid": result["geometry_ids"].numpy().astype(np.int64),
        "prim": result["primitive_ids"].numpy().astype(np.int64),
        "uvs": result["primitive_uvs"].numpy(),
        "normals": result["primitive_normals"].numpy(),
        "directions": directions,
        "ray_length": pixel_ray_lengths(camera).reshape(-1),
    }


def _albedo(placed: list[Placed], g: np.ndarray, p: np.ndarray, barycentric: np.ndarray, points_world: np.ndarray,
            normals_world: np.ndarray) -> np.ndarray:
    """sRGB albedo (N, 3) float32 of hits on surfaces ``g`` (N,), faces ``p`` (N,)."""
    offsets = np.cumsum([0] + [item.surface.n_faces for item in placed])
    face = offsets[g] + p
    face_rgb = np.concatenate([item.surface.face_rgb for item in placed])
    face_pattern = np.concatenate([item.surface.face_pattern for item in placed])
    albedo = face_rgb[face]

    pattern = face_pattern[face]
    if np.any(pattern >= 0):
        face_tile = np.concatenate([item.surface.face_tile_m for item in placed])
        face_strength = np.concatenate([item.surface.face_strength for item in placed])
        local_points, local_normals = points_world, normals_world
        # Surfaces placed at identity (the room) are already in their own frame; transform only the others.
        moving = np.array([not np.array_equal(item.T_world_surface, np.eye(4)) for item in placed])
        sel = np.flatnonzero(moving[g])
        if len(sel):
            T = inv_T(np.stack([item.T_world_surface for item in placed])).astype(np.float32)[g[sel]]
            local_points, local_normals = points_world.copy(), normals_world.copy()
            local_points[sel] = np.einsum("nij,nj->ni", T[:, :3, :3], points_world[sel]) + T[:, :3, 3]
            local_normals[sel] = np.einsum("nij,nj->ni", T[:, :3, :3], normals_world[sel])
        value = triplanar_lookup(local_points, local_normals, np.maximum(pattern, 0), face_tile[face])
        factor = np.where(pattern >= 0, 1.0 + face_strength[face] * (value - 1.0), np.float32(1.0))
        albedo *= factor[:, None]

    textured = [i for i, item in enumerate(placed) if item.surface.texture is not None]
    if textured:
        is_textured = np.zeros(len(placed) + 1, bool)
        is_textured[textured] = True
        hits = np.flatnonzero(is_textured[g])
        order = hits[np.argsort(g[hits], kind="stable")]
        bounds = np.searchsorted(g[order], textured + [len(placed)])
        for k, index in enumerate(textured):
            rows = order[bounds[k]:bounds[k + 1]]
            if not len(rows):
                continue
            surface = placed[index].surface
            uv_faces = surface.face_uv[p[rows]]  # (n, 3, 2)
            b1, b2 = barycentric[rows, 0:1], barycentric[rows, 1:2]
            uv = (1 - b1 - b2) * uv_faces[:, 0] + b1 * uv_faces[:, 1] + b2 * uv_faces[:, 2]
            th, tw = surface.texture.shape[:2]
            col = np.clip((uv[:, 0] % 1.0) * tw, 0, tw - 1).astype(np.intp)
            row = np.clip((1.0 - uv[:, 1] % 1.0) * th, 0, th - 1).astype(np.intp)
            albedo[rows] = surface.texture[row, col].astype(np.float32) / 255.0
    return np.clip(albedo, 0.0, 1.0)
