"""Scene composition: base tabletop (`assets/scene.xml`) + robot layer + task layer + scene look.

Each layer only adds to a `mujoco.MjSpec`; the env compiles a fresh spec for every episode, so the
variation (object shapes and sizes, table texture, lights) can change anything, and nothing of one
episode leaks into the next.
"""

from __future__ import annotations

from pathlib import Path

import mujoco

from shared.sim.robots import RobotSpec
from shared.sim.tasks.base import Task
from shared.sim.variation import SceneLook, Variation

SCENE_XML = Path(__file__).with_name("assets") / "scene.xml"


def apply_look(spec: mujoco.MjSpec, look: SceneLook) -> None:
    """Table colour or texture, key light direction and colour, ambient light."""
    table = spec.geom("table")
    if look.table_texture == "flat":
        table.rgba = [*look.table_rgb, 1.0]
    else:
        builtin = (
            mujoco.mjtBuiltin.mjBUILTIN_CHECKER
            if look.table_texture == "checker"
            else mujoco.mjtBuiltin.mjBUILTIN_GRADIENT
        )
        spec.add_texture(
            name="table",
            type=mujoco.mjtTexture.mjTEXTURE_2D,
            builtin=builtin,
            rgb1=list(look.table_rgb),
            rgb2=list(look.table_rgb2),
            width=64,
            height=64,
        )
        mat = spec.add_material(name="table", texrepeat=[6, 6])
        mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "table"
        table.material = "table"
        table.rgba = [1.0, 1.0, 1.0, 1.0]
    key = spec.light("key")
    key.dir = list(look.light_dir)
    key.diffuse = list(look.light_diffuse)
    spec.visual.headlight.ambient = list(look.ambient)


def build_scene(robot: RobotSpec, task: Task, variation: Variation, image_size: int, n_views: int) -> mujoco.MjSpec:
    spec = mujoco.MjSpec.from_file(str(SCENE_XML))
    spec.visual.global_.offwidth = max(spec.visual.global_.offwidth, image_size * n_views)
    spec.visual.global_.offheight = max(spec.visual.global_.offheight, image_size)
    apply_look(spec, variation.look)
    robot.build(spec)
    task.build(spec, variation)
    return spec
