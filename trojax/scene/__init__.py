"""Scenes: objects (primitives, library meshes, hulls, mass) and the Scene container."""

from trojax.scene.objects import (DENSITY, FRICTION, MAX_HULL_VERTICES, SIZE_RANGE, SceneObject, box,
                                  capsule, collision_shapes, cylinder, hull_vertices, library_mesh,
                                  make_object, mass_properties, normalize, random_hull, sphere)
from trojax.scene.scene import ENV_KINDS, NUM_ENV_POINTS, NUM_OBJECT_POINTS, EnvSpec, Scene, resting_pose

__all__ = ["DENSITY", "ENV_KINDS", "FRICTION", "MAX_HULL_VERTICES", "NUM_ENV_POINTS", "NUM_OBJECT_POINTS",
           "SIZE_RANGE", "EnvSpec", "Scene", "SceneObject", "box", "capsule", "collision_shapes",
           "cylinder", "hull_vertices", "library_mesh", "make_object", "mass_properties", "normalize",
           "random_hull", "resting_pose", "sphere"]
