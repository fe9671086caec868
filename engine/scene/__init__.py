"""Scenes: loaded by Mitsuba itself (scalar_rgb, shapes kept separate), converted to numpy.

The modules, each importing only those below it:
  loader      load_scene: a built-in name, a Mitsuba XML file or a Python file, cached on disk
  check       `scenes --check`: what a scene holds and whether it loads
  builtin     the built-in scenes and the external ones on PHOTONBENCH_SCENE_PATH
  convert     a loaded Mitsuba scene -> Scene (refuses what the renderer cannot reproduce)
  parse       Mitsuba's parser with $name parameters (--define) and the integrator dropped
  tessellate  analytic shapes as triangles, to a stated accuracy
  textures    bitmap textures on diffuse reflectance, as Mitsuba looks them up
  normals     shading normals: vertex normals interpolated at the hit; where rays leave
  record      the Scene and Materials records and the material kinds
  paths       cache_dir, where converted scenes and generated meshes are kept
This face re-exports what callers use: `from engine.scene import load_scene, DIFFUSE, ...`.
"""
from .convert import CONVERTER_VERSION, convert_mitsuba_scene, dict_from_python, scene_from_dict, scene_from_xml
from .loader import load_scene
from .paths import cache_dir
from .record import DIELECTRIC, DIFFUSE, MATERIAL_KINDS, MIRROR, Materials, Scene

__all__ = ["CONVERTER_VERSION", "DIELECTRIC", "DIFFUSE", "MATERIAL_KINDS", "MIRROR", "Materials", "Scene",
           "cache_dir", "convert_mitsuba_scene", "dict_from_python", "load_scene", "scene_from_dict",
           "scene_from_xml"]
