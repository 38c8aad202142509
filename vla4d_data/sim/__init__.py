"""The simulator boundary: LIBERO, robosuite and MuJoCo behind one face. Every quirk of theirs is handled here
and nowhere else; the rest of vla4d sees plain arrays and dataclasses.

* :mod:`vla4d_data.sim.env`: LIBERO's setup (config file, assets, headless GL), the task catalogue and
  :class:`LiberoSim`, one task's environment with exact state restore, cameras and proprioception;
* :mod:`vla4d_data.sim.camera`: back-projection and projection with the stored camera matrices;
* :mod:`vla4d_data.sim.catalog`: the 40 tasks as rows (``manifests/tasks.json``).
"""

from vla4d_data.schema import CONTROL_FREQ_HZ
from vla4d_data.sim.camera import DEPTH_SAMPLE_OFFSET, backproject, project
from vla4d_data.sim.env import (
    CAMERA_ALIASES,
    DEFAULT_CAMERAS,
    GL_PACKAGES_HINT,
    IMAGE_CONVENTION,
    STEP_LIMITS,
    SUITES,
    VISUAL_STATE_RULE,
    CameraFrame,
    LiberoSim,
    Proprio,
    SimConfig,
    SimError,
    TaskSpec,
    assets_dir,
    check_suite,
    configure_libero,
    get_task,
    libero_modules,
    list_tasks,
    load_init_states,
    package_dir,
    relocate_assets,
    select_gl_backend,
    versions,
    vla4d_home,
)

__all__ = [
    "CAMERA_ALIASES",
    "CONTROL_FREQ_HZ",
    "DEFAULT_CAMERAS",
    "DEPTH_SAMPLE_OFFSET",
    "GL_PACKAGES_HINT",
    "IMAGE_CONVENTION",
    "STEP_LIMITS",
    "SUITES",
    "VISUAL_STATE_RULE",
    "CameraFrame",
    "LiberoSim",
    "Proprio",
    "SimConfig",
    "SimError",
    "TaskSpec",
    "assets_dir",
    "backproject",
    "check_suite",
    "configure_libero",
    "get_task",
    "libero_modules",
    "list_tasks",
    "load_init_states",
    "package_dir",
    "project",
    "relocate_assets",
    "select_gl_backend",
    "versions",
    "vla4d_home",
]
