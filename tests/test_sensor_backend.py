"""GL backend selection (egl, then osmesa) and its error when neither works."""

import os
import subprocess
import sys

import pytest

from l2s_mj.errors import L2SError
from l2s_mj.sensor.gl import DEBIAN_PACKAGES, backend_available, select_gl_backend


def test_explicit_mujoco_gl_wins():
    environ = {"MUJOCO_GL": "osmesa"}
    assert select_gl_backend(environ, probe=lambda name: False) == "osmesa"


def test_unset_picks_egl_then_osmesa():
    environ = {}
    assert select_gl_backend(environ, probe=lambda name: True) == "egl" and environ["MUJOCO_GL"] == "egl"
    environ = {}
    assert select_gl_backend(environ, probe=lambda name: name == "osmesa") == "osmesa"
    assert environ["MUJOCO_GL"] == "osmesa"


def test_neither_backend_names_the_packages():
    with pytest.raises(L2SError) as error:
        select_gl_backend({}, probe=lambda name: False)
    message = str(error.value)
    assert "\n" not in message
    assert all(package in message for package in " ".join(DEBIAN_PACKAGES.values()).split())


def test_bogus_mujoco_gl_is_rejected():
    with pytest.raises(L2SError, match="MUJOCO_GL"):
        select_gl_backend({"MUJOCO_GL": "vulkan"})


def test_this_machine_has_a_backend():
    assert backend_available("egl") or backend_available("osmesa")


MISSING_LIBRARIES = """
import ctypes, sys
real_cdll = ctypes.CDLL
def missing(name, *args, **kwargs):
    if name and ("EGL" in str(name) or "OSMesa" in str(name)):
        raise OSError(f"{name}: cannot open shared object file: No such file or directory")
    return real_cdll(name, *args, **kwargs)
ctypes.CDLL = missing
from l2s_mj.cli import main
sys.exit(main(["sensor", "check", "--scene", "default"]))
"""


def test_cli_exits_2_with_one_line_when_gl_is_missing():
    environ = {key: value for key, value in os.environ.items() if key not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    result = subprocess.run([sys.executable, "-c", MISSING_LIBRARIES], env=environ, capture_output=True,
                            text=True, timeout=120)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "libegl1" in lines[0] and "libosmesa6" in lines[0]


def test_raycast_needs_no_gl():
    script = ("import mujoco, numpy as np\n"
              "from l2s_mj.geometry import CameraSpec, Pose\n"
              "from l2s_mj.sensor import DepthCamera\n"
              "xml = '<mujoco><worldbody><geom type=\"box\" pos=\"6 0 0\" size=\"1 9 9\"/>"
              "<body name=\"rig\"><freejoint name=\"rig_joint\"/>"
              "<camera name=\"depth_cam\" quat=\"0 1 0 0\"/><camera name=\"left_cam\" quat=\"0 1 0 0\"/>"
              "<camera name=\"right_cam\" quat=\"0 1 0 0\"/><geom size=\"0.5\" group=\"4\"/></body>"
              "</worldbody></mujoco>'\n"
              "frame = DepthCamera(mujoco.MjModel.from_xml_string(xml), CameraSpec(40, 30), 'raycast')"
              ".render(Pose(0, 0, 0))\n"
              "assert np.allclose(frame.planar, 5.0)\n")
    environ = dict(os.environ, MUJOCO_GL="disable")
    result = subprocess.run([sys.executable, "-c", script], env=environ, capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr


RENDER_AFTER_MUJOCO_IMPORT = """
import mujoco  # imported first, with MUJOCO_GL unset: MuJoCo alone would pick GLFW
import numpy as np
from l2s_mj.geometry import CameraSpec, Pose
from l2s_mj.sensor import DepthCamera
xml = ('<mujoco><worldbody><geom type="box" pos="6 0 0" size="1 9 9"/><body name="rig">'
       '<freejoint name="rig_joint"/><camera name="depth_cam" quat="0 1 0 0"/>'
       '<camera name="left_cam" quat="0 1 0 0"/><camera name="right_cam" quat="0 1 0 0"/>'
       '<geom size="0.5" group="4"/></body></worldbody></mujoco>')
camera = DepthCamera(mujoco.MjModel.from_xml_string(xml), CameraSpec(40, 30))
assert np.allclose(camera.render(Pose(0, 0, 0)).planar, 5.0)
print("ok")
"""


def test_render_works_whatever_the_import_order_and_exits_cleanly():
    environ = {key: value for key, value in os.environ.items() if key not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    environ.pop("DISPLAY", None)
    result = subprocess.run([sys.executable, "-c", RENDER_AFTER_MUJOCO_IMPORT], env=environ,
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0 and result.stdout.strip() == "ok", result.stderr
    assert "Traceback" not in result.stderr and "Exception" not in result.stderr
