"""Radiosity core: pure Python + NumPy + embreex, no bpy.

    from radiosity_addon.core import PatchScene, solve, form_factor_matrix
"""
from .geometry import PatchScene
from .formfactors import form_factor_matrix, form_factor_rows, SceneTooLarge
from .solve import solve, Solution, ProgressInfo, NothingEmits, matrix_solve, progressive_refinement
from .reconstruct import (corner_values, vertex_values, smooth_corner_values, corner_radiance,
                          vertex_radiance, corners_to_vertices)
from .lights import PointLight, SpotLight, SunLight, AreaLight
from .progress import Cancelled, StageProgress, eta_seconds, progress_fraction
from .raycast import AlphaCutout

__all__ = ["PatchScene", "solve", "form_factor_matrix", "form_factor_rows", "Solution",
           "ProgressInfo", "NothingEmits", "SceneTooLarge", "matrix_solve",
           "progressive_refinement", "corner_values", "vertex_values", "smooth_corner_values",
           "corner_radiance", "vertex_radiance", "corners_to_vertices",
           "PointLight", "SpotLight", "SunLight", "AreaLight", "Cancelled", "StageProgress",
           "eta_seconds", "progress_fraction", "AlphaCutout"]
