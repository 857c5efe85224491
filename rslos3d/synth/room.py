"""A textured room around the robot: floor, walls, a door, a table, a shelf and clutter (label 0).

World frame = the robot's base frame: x forward, y left, z up, floor at z = 0. The robot
stands at the origin facing +x; the table stands in front of it, beyond the gripper's reach.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from ..contract import LABEL_BACKGROUND
from .surfaces import Material, Surface, surface_from_parts


@dataclass(frozen=True)
class RoomConfig:
    """Room layout in metres (world frame)."""

    x_min_m: float = -2.6
    x_max_m: float = 3.4
    y_half_m: float = 3.0
    height_m: float = 2.7
    table_near_x_m: float = 1.35  #: beyond the demo arm's ~0.95 m reach
    table_depth_m: float = 0.8
    table_width_m: float = 1.4
    table_height_m: float = 0.74
    clutter_count: int = 9


def _box(extents, center) -> trimesh.Trimesh:
    box = trimesh.creation.box(extents=extents)
    box.apply_translation(center)
    return box


def _cylinder(radius, height, center) -> trimesh.Trimesh:
    cylinder = trimesh.creation.cylinder(radius=radius, height=height, sections=24)
    cylinder.apply_translation(center)
    return cylinder


def _random_color(rng: np.random.Generator, saturation: tuple[float, float] = (0.2, 0.8)) -> tuple[float, float, float]:
    import colorsys

    return colorsys.hsv_to_rgb(rng.uniform(0, 1), rng.uniform(*saturation), rng.uniform(0.35, 0.9))


def build_room(rng: np.random.Generator, config: RoomConfig = RoomConfig()) -> list[Surface]:
    """The room's surfaces, all in the world frame; colours and clutter drawn from ``rng``."""
    c = config
    cx = (c.x_min_m + c.x_max_m) / 2
    length = c.x_max_m - c.x_min_m
    wall_color = _random_color(rng, (0.05, 0.25))
    wall = Material(wall_color, "paint", 0.8, 1.0)
    surfaces = [
        surface_from_parts("floor", LABEL_BACKGROUND, [(_box((length, 2 * c.y_half_m, 0.02), (cx, 0, -0.01)),
                                                        Material((0.55, 0.38, 0.24), "wood", 1.2, 1.0))]),
        surface_from_parts("ceiling", LABEL_BACKGROUND,
                           [(_box((length, 2 * c.y_half_m, 0.02), (cx, 0, c.height_m + 0.01)),
                                                          Material((0.92, 0.92, 0.9), "paint", 1.0, 0.5))]),
        surface_from_parts("walls", LABEL_BACKGROUND, [
            (_box((0.02, 2 * c.y_half_m, c.height_m), (c.x_max_m + 0.01, 0, c.height_m / 2)), wall),
            (_box((0.02, 2 * c.y_half_m, c.height_m), (c.x_min_m - 0.01, 0, c.height_m / 2)), wall),
            (_box((length, 0.02, c.height_m), (cx, c.y_half_m + 0.01, c.height_m / 2)), wall),
            (_box((length, 0.02, c.height_m), (cx, -c.y_half_m - 0.01, c.height_m / 2)), wall),
            (_box((length, 0.01, 0.1), (cx, c.y_half_m - 0.005, 0.05)), Material((0.2, 0.2, 0.2))),
            (_box((length, 0.01, 0.1), (cx, -c.y_half_m + 0.005, 0.05)), Material((0.2, 0.2, 0.2))),
        ]),
        # A white door: white robot against white doors is a real trap for colour models.
        surface_from_parts("door", LABEL_BACKGROUND, [
            (_box((0.9, 0.04, 2.05), (rng.uniform(0.0, 2.0), c.y_half_m - 0.02, 1.025)),
             Material((0.94, 0.94, 0.92), "paint", 0.5, 0.6)),
            (_box((0.12, 0.06, 0.03), (0.0, c.y_half_m - 0.06, 1.0)), Material((0.6, 0.6, 0.62))),
        ]),
        surface_from_parts("picture", LABEL_BACKGROUND, [
            (_box((0.02, 0.9, 0.6), (c.x_max_m - 0.01, rng.uniform(-1.5, 1.5), 1.6)),
             Material(_random_color(rng), "checker", 0.6, 0.8)),
        ]),
    ]
    # Table in front of the robot.
    x0, x1 = c.table_near_x_m, c.table_near_x_m + c.table_depth_m
    top_z = c.table_height_m
    wood = Material((0.5, 0.33, 0.2), "wood", 0.9, 1.0)
    legs = [(_box((0.05, 0.05, top_z - 0.04), (x, y, (top_z - 0.04) / 2)), Material((0.15, 0.15, 0.15)))
            for x in (x0 + 0.05, x1 - 0.05) for y in (-c.table_width_m / 2 + 0.05, c.table_width_m / 2 - 0.05)]
    surfaces.append(surface_from_parts("table", LABEL_BACKGROUND,
                                       [(_box((c.table_depth_m, c.table_width_m, 0.04),
                                              ((x0 + x1) / 2, 0, top_z - 0.02)), wood)] + legs))
    # Shelf against the far wall, with boxes on it.
    shelf_parts = [(_box((0.35, 1.6, 0.03), (c.x_max_m - 0.2, -1.6, z)), Material((0.8, 0.78, 0.74), "grain", 0.5, 0.5))
                   for z in (0.4, 0.9, 1.4, 1.9)]
    shelf_parts += [(_box((0.35, 0.03, 1.95), (c.x_max_m - 0.2, y, 0.975)),
                     Material((0.8, 0.78, 0.74), "grain", 0.5, 0.5))
                    for y in (-2.4, -0.8)]
    for z in (0.4, 0.9, 1.4):
        for y in np.arange(-2.3, -0.9, 0.28):
            if rng.uniform() < 0.7:
                h = rng.uniform(0.12, 0.35)
                shelf_parts.append((_box((0.25, 0.2, h), (c.x_max_m - 0.22, y + 0.1, z + 0.015 + h / 2)),
                                    Material(_random_color(rng), rng.choice(["label", "stripes", "paint"]), 0.3, 0.7)))
    surfaces.append(surface_from_parts("shelf", LABEL_BACKGROUND, shelf_parts))
    # Clutter on the table and the floor.
    clutter = []
    for _ in range(c.clutter_count):
        on_table = rng.uniform() < 0.6
        if on_table:
            x, y, z0 = (rng.uniform(x0 + 0.1, x1 - 0.1),
                        rng.uniform(-c.table_width_m / 2 + 0.1, c.table_width_m / 2 - 0.1), top_z)
        else:
            x, y, z0 = rng.uniform(1.0, c.x_max_m - 0.5), rng.uniform(-c.y_half_m + 0.3, c.y_half_m - 0.3) * 0.9, 0.0
            if abs(y) < 1.0 and x < x1 + 0.2:
                y = np.sign(y or 1.0) * (1.0 + abs(y))
        size = rng.uniform(0.06, 0.25 if on_table else 0.45)
        material = Material(_random_color(rng, (0.1, 0.9)), rng.choice(["label", "stripes", "dots", "fabric", "paint"]),
                            0.25, 0.8)
        if rng.uniform() < 0.5:
            part = _box((size, size * rng.uniform(0.5, 1.5), size * rng.uniform(0.5, 1.5)), (x, y, 0))
        else:
            part = _cylinder(size / 2.5, size * rng.uniform(0.8, 2.0), (x, y, 0))
        part.apply_translation((0, 0, z0 - part.bounds[0, 2]))
        clutter.append((part, material))
    surfaces.append(surface_from_parts("clutter", LABEL_BACKGROUND, clutter))
    return surfaces
