"""Depth camera: exact wall depth, rendered == ray-cast, projection convention, stereo, check."""

from types import SimpleNamespace

import mujoco
import numpy as np
import pytest

from l2s_mj.errors import L2SError
from l2s_mj.geometry import CameraSpec, Pose
from l2s_mj.sensor import DepthCamera, SGBMParameters, StereoDepth
from l2s_mj.sensor.camera import coarse_planes
from l2s_mj.sensor.check import pose_problems, sensor_check

SMALL = CameraSpec(160, 120, 90.0)
WALL_X = 260.0


def rig_xml(spec: CameraSpec = CameraSpec()) -> str:
    """The rig exactly as docs/ARCHITECTURE.md specifies it."""
    cameras = "".join(f'<camera name="{name}" pos="{x} 0 0" quat="0 1 0 0" fovy="{spec.vfov_deg}"/>'
                      for name, x in (("depth_cam", 0), ("left_cam", -0.25), ("right_cam", 0.25)))
    return (f'<body name="rig"><freejoint name="rig_joint"/>{cameras}'
            '<geom name="rig_box" type="box" size="0.5 0.5 0.5" group="4" contype="2" conaffinity="1"/></body>')


def scene_xml(geoms: str, textured: bool = False, sky: bool = True) -> str:
    skybox = ('<texture name="sky" type="skybox" builtin="gradient" mark="random" random="0.3" '
              'rgb1="0.5 0.7 1" rgb2="0.9 0.9 1" markrgb="1 1 1" width="512" height="3072"/>') if sky else ""
    asset = ('<asset><texture name="noise" type="2d" builtin="flat" mark="random" random="0.5" '
             'rgb1="0.4 0.4 0.4" rgb2="1 1 1" width="128" height="128"/>'
             f'<material name="noise" texture="noise" texrepeat="2 1"/>{skybox}</asset>') if textured else ""
    return f"""<mujoco><option gravity="0 0 0"/><statistic extent="100" center="0 0 0"/>
    <visual><map znear="0.001" zfar="4"/><global offwidth="640" offheight="480"/>
    <quality shadowsize="0"/></visual>{asset}
    <worldbody><light pos="0 0 50" dir="1 0 -1" directional="true"/>{geoms}{rig_xml()}</worldbody></mujoco>"""


VISUAL = 'group="1" contype="0" conaffinity="0"'
HULL = 'group="3" contype="1" conaffinity="2"'


@pytest.fixture(scope="module")
def wall_model():
    # A visual-only wall facing -X, and a collision hull (group 3) in front of it that no sensor may see.
    geoms = (f'<geom name="wall" type="box" pos="{WALL_X + 1} 0 0" size="1 600 600" {VISUAL}/>'
             f'<geom name="hull" type="box" pos="{WALL_X - 0.3} 0 0" size="0.1 50 50" {HULL}/>')
    return mujoco.MjModel.from_xml_string(scene_xml(geoms))


def blocks_xml() -> str:
    """Boxes whose visual geoms stick far out of their small hulls (mj_multiRay body culling trap)."""
    geoms = ['<geom name="ground" type="plane" size="300 300 1"/>']
    rng = np.random.default_rng(3)
    for index in range(8):
        x, y = rng.uniform(8, 60), rng.uniform(-40, 40)
        geoms.append(f'<body name="b{index}" pos="{x:.2f} {y:.2f} 0">'
                     f'<geom type="box" pos="0 0 6" euler="0 0 {rng.uniform(0, 90):.1f}" size="3 4 6" {VISUAL}/>'
                     f'<geom type="box" pos="0 0 1" size="0.5 0.5 0.5" {HULL}/></body>')
    return scene_xml("".join(geoms))


@pytest.fixture(scope="module")
def blocks_model():
    return mujoco.MjModel.from_xml_string(blocks_xml())


@pytest.mark.parametrize("backend", ["render", "raycast"])
def test_wall_at_known_distances_gives_exact_depth(wall_model, backend):
    with DepthCamera(wall_model, SMALL, backend) as camera:
        for distance in (0.5, 1.0, 5.0, 20.0, 100.0, 250.0):
            frame = camera.render(Pose(WALL_X - distance, 0.0, 0.0))
            assert frame.valid.all()
            np.testing.assert_allclose(frame.planar, distance, rtol=1e-6, atol=1e-6)
            ranges = frame.ranges()
            np.testing.assert_allclose(ranges, distance * np.linalg.norm(SMALL.pixel_directions(), axis=-1),
                                       rtol=1e-5)


@pytest.mark.parametrize("backend", ["render", "raycast"])
def test_sky_is_no_return_not_far_plane(wall_model, backend):
    with DepthCamera(wall_model, SMALL, backend) as camera:
        frame = camera.render(Pose(0.0, 0.0, 0.0, yaw=180.0))
        assert frame.no_return.all() and np.isnan(frame.planar).all() and not frame.dropped.any()
        rays = frame.to_rays(stride=4)
        assert rays.no_return.all() and np.isinf(rays.ranges).all()


def test_rendered_equals_raycast(blocks_model):
    spec = CameraSpec(320, 240, 90.0)
    with DepthCamera(blocks_model, spec) as rendered, DepthCamera(blocks_model, spec, "raycast") as cast:
        for pose in (Pose(0, 0, 2, 10), Pose(-5, 3, 12, 340, -20), Pose(2, -2, 1.5, 30, 5, 10)):
            a, b = rendered.render(pose), cast.render(pose)
            same = rendered.render_geom_ids(pose) == cast.render_geom_ids(pose)
            assert (a.valid != b.valid).mean() < 1e-3
            both = a.valid & b.valid & (b.planar < 100)
            assert both.sum() > 0.5 * both.size and (both & ~same).mean() < 1e-3
            keep = both & same
            assert np.abs(a.planar[keep].astype(float) - b.planar[keep]).max() <= 1e-3


def test_the_coarse_ground_plane_is_within_1_mm_of_ray_casting(blocks_model):
    """The ground drawn as MuJoCo's default plane (``coarse_planes``) keeps rendered depth within
    1 mm of ray casting on every ground pixel nearer than 100 m, also at grazing incidence from low
    camera heights."""
    spec = CameraSpec(320, 240, 90.0)
    ground = mujoco.mj_name2id(blocks_model, mujoco.mjtObj.mjOBJ_GEOM, "ground")
    with DepthCamera(blocks_model, spec) as rendered, DepthCamera(blocks_model, spec, "raycast") as cast:
        pixels = 0
        for pose in (Pose(0, 0, 1.5, 10), Pose(-100, 50, 1.5, 300, -2), Pose(-5, 3, 12, 340, -20),
                     Pose(2, -2, 3, 30, -45, 10), Pose(120, -80, 40, 150, -30)):
            a, b = rendered.render(pose), cast.render(pose)
            on_ground = (cast.render_geom_ids(pose) == ground) & (rendered.render_geom_ids(pose) == ground)
            on_ground &= a.valid & b.valid & (b.planar < 100)
            pixels += int(on_ground.sum())
            assert np.abs(a.planar[on_ground].astype(float) - b.planar[on_ground]).max() <= 1e-3
        assert pixels > spec.width * spec.height


def test_depth_frame_is_mujoco_renderers_depth_image(blocks_model):
    """The camera's own readback (flip, float64 linearisation, far test) gives mujoco.Renderer's
    depth image of the same scene (planes drawn coarse) pixel for pixel, on poses with ground, boxes
    and sky; the renderer's flags are kept."""
    spec = CameraSpec(160, 120, 90.0)
    samples = blocks_model.vis.quality.offsamples
    blocks_model.vis.quality.offsamples = 0
    reference = mujoco.Renderer(blocks_model, height=spec.height, width=spec.width)
    blocks_model.vis.quality.offsamples = samples
    with DepthCamera(blocks_model, spec) as camera, reference:
        flags = camera._renderer.scene.flags.copy()
        reference.enable_depth_rendering()
        seen = set()
        for pose in (Pose(0, 0, 2, 10), Pose(-5, 3, 12, 340, -20), Pose(2, -2, 1.5, 30, 5, 10), Pose(0, 0, 3, 200)):
            frame = camera.render(pose)
            reference.update_scene(camera.data, camera.camera_ids[0], camera._option)
            coarse_planes(reference.scene)
            expected = reference.render()
            sky = ~(expected < 0.99 * camera.far)
            seen |= {"sky"} if sky.any() else set()
            seen |= {"surface"} if not sky.all() else set()
            assert np.array_equal(frame.no_return, sky)
            assert np.array_equal(frame.planar[~sky], expected[~sky]) and np.isnan(frame.planar[sky]).all()
        assert seen == {"sky", "surface"}
        assert np.array_equal(camera._renderer.scene.flags, flags)


def test_a_closed_cameras_renderer_serves_the_next_camera_with_the_same_depth(blocks_model):
    """A renderer nobody holds stays open for the next camera on the same model (the next
    episode in a worker) and renders what a fresh model's renderer renders; a forked child
    forgets the parent's renderers."""
    import os

    from l2s_mj.sensor.camera import IDLE_RENDERERS_KEPT, RENDERERS

    spec = CameraSpec(96, 72, 90.0)
    poses = (Pose(0, 0, 2, 10), Pose(-5, 3, 12, 340, -20))
    with DepthCamera(blocks_model, spec) as camera:
        first = camera._renderer
        before = [camera.render(pose).planar for pose in poses]
    with DepthCamera(blocks_model, spec) as camera:
        assert camera._renderer is first
        again = [camera.render(pose).planar for pose in poses[::-1]][::-1]
    with DepthCamera(mujoco.MjModel.from_xml_string(blocks_xml()), spec) as camera:
        fresh = [camera.render(pose).planar for pose in poses]
    for a, b, c in zip(before, again, fresh):
        assert np.array_equal(a, b, equal_nan=True) and np.array_equal(a, c, equal_nan=True)
    others = [mujoco.MjModel.from_xml_string(blocks_xml()) for _ in range(IDLE_RENDERERS_KEPT + 1)]
    for model in others:
        DepthCamera(model, spec).close()
    idle = [entry[0] for entry in RENDERERS._entries.values() if entry[2] <= 0]
    assert len(idle) == IDLE_RENDERERS_KEPT and all(model is not blocks_model for model in idle)
    read, write = os.pipe()
    child = os.fork()
    if child == 0:
        os.write(write, bytes([len(RENDERERS._entries)]))
        os._exit(0)
    os.waitpid(child, 0)
    assert os.read(read, 1) == bytes([0]) and len(RENDERERS._entries) > 0


def test_llvmpipe_without_helper_threads_renders_the_same_depth(tmp_path):
    """The pool workers' LP_NUM_THREADS (executor.WORKER_ENV) changes no depth value."""
    import os
    import subprocess
    import sys

    from l2s_mj.executor import WORKER_ENV

    script = (
        "import sys, numpy as np, mujoco\n"
        "from l2s_mj.geometry import CameraSpec, Pose\n"
        "from l2s_mj.sensor import DepthCamera\n"
        "model = mujoco.MjModel.from_xml_string(open(sys.argv[1]).read())\n"
        "with DepthCamera(model, CameraSpec(160, 120, 90.0)) as camera:\n"
        "    np.save(sys.argv[2], np.stack([camera.render(p).planar for p in (Pose(0, 0, 2, 10), Pose(-5, 3, 12, 340))]))\n"
    )
    (tmp_path / "scene.xml").write_text(blocks_xml())
    depths = []
    for threads in (None, WORKER_ENV["LP_NUM_THREADS"]):
        env = {k: v for k, v in os.environ.items() if k != "LP_NUM_THREADS"}
        env |= {"LP_NUM_THREADS": threads} if threads is not None else {}
        out = tmp_path / f"depth-{threads}.npy"
        subprocess.run([sys.executable, "-c", script, str(tmp_path / "scene.xml"), str(out)], env=env, check=True)
        depths.append(np.load(out))
    assert np.array_equal(depths[0], depths[1], equal_nan=True) and np.isfinite(depths[0]).any()


def test_raycast_sees_visual_geoms_outside_their_hulls(blocks_model):
    pose = Pose(0, 0, 10, 10, -10)
    with DepthCamera(blocks_model, SMALL, "raycast") as cast, DepthCamera(blocks_model, SMALL) as rendered:
        ids, rendered_ids = cast.render_geom_ids(pose), rendered.render_geom_ids(pose)
    groups = blocks_model.geom_group[ids[ids >= 0]]
    assert (groups == 1).sum() > 0.05 * ids.size and set(np.unique(groups)) <= {0, 1}
    assert (ids != rendered_ids).mean() < 2e-3


def test_rig_quaternion_is_the_pose_rotation():
    from l2s_mj.scenes.rig import rig_quaternion

    rng = np.random.default_rng(0)
    for yaw, pitch, roll in rng.uniform(-360, 360, (200, 3)):
        pose = Pose(0, 0, 0, yaw, pitch, roll)
        matrix = np.empty(9)
        mujoco.mju_quat2Mat(matrix, rig_quaternion(pose))
        np.testing.assert_allclose(matrix.reshape(3, 3), pose.rotation(), atol=1e-12)


def test_projection_convention():
    """A point in front, to the right and above the camera projects right of and above the centre."""
    pose = Pose(1.0, 2.0, 3.0, yaw=30.0, pitch=10.0)
    point_camera = np.array([2.0, -1.5, 10.0])  # right (x), up (-y), forward (z)
    point_world = pose.rotation() @ point_camera + pose.position
    marker = f'<geom type="sphere" pos="{point_world[0]} {point_world[1]} {point_world[2]}" size="0.2" {VISUAL}/>'
    model = mujoco.MjModel.from_xml_string(scene_xml(marker))
    spec = CameraSpec(320, 240, 90.0)
    u = spec.fx * point_camera[0] / point_camera[2] + spec.cx
    v = spec.fy * point_camera[1] / point_camera[2] + spec.cy
    assert u > spec.cx and v < spec.cy
    for backend in ("render", "raycast"):
        with DepthCamera(model, spec, backend) as camera:
            frame = camera.render(pose)
        rows, cols = np.nonzero(frame.valid)
        assert abs(cols.mean() + 0.5 - u) < 0.5 and abs(rows.mean() + 0.5 - v) < 0.5
        points = frame.points_world()[frame.valid]
        assert np.linalg.norm(points - point_world, axis=1).max() < 0.2 + 1e-3
        rays = frame.to_rays()
        hit = np.isfinite(rays.ranges)
        ends = rays.origin + rays.directions[hit] * rays.ranges[hit, None]
        np.testing.assert_allclose(ends, points, atol=1e-4)


def test_hulls_and_rig_are_invisible(wall_model):
    with DepthCamera(wall_model, SMALL) as camera:
        ids = camera.render_geom_ids(Pose(WALL_X - 3.0, 0, 0))
    assert set(np.unique(ids)) == {mujoco.mj_name2id(wall_model, mujoco.mjtObj.mjOBJ_GEOM, "wall")}


def test_fovy_follows_spec_and_resolutions(wall_model):
    for spec in (CameraSpec(160, 120), CameraSpec(320, 240), CameraSpec(640, 480), CameraSpec(320, 240, 60.0)):
        with DepthCamera(wall_model, spec) as camera:
            frame = camera.render(Pose(WALL_X - 10.0, 0, 0))
        assert frame.planar.shape == (spec.height, spec.width)
        assert np.allclose(wall_model.cam_fovy, spec.vfov_deg)
        np.testing.assert_allclose(frame.planar, 10.0, rtol=1e-6)


def test_bad_input(wall_model):
    with pytest.raises(L2SError, match="offwidth/offheight"):
        DepthCamera(wall_model, CameraSpec(1280, 960))
    with pytest.raises(L2SError, match="backend"):
        DepthCamera(wall_model, SMALL, "lidar")
    no_rig = mujoco.MjModel.from_xml_string('<mujoco><worldbody><geom size="1"/></worldbody></mujoco>')
    with pytest.raises(L2SError, match="rig"):
        DepthCamera(no_rig, SMALL, "raycast")
    with pytest.raises(L2SError, match="stride"):
        DepthCamera(wall_model, SMALL, "raycast").render(Pose(0, 0, 0)).to_rays(0)


def test_stereo_on_textured_wall():
    spec = CameraSpec(320, 240, 90.0)
    geoms = (f'<geom type="box" pos="8 0 0" size="0.5 20 8" material="noise" {VISUAL}/>'
             f'<geom type="box" pos="4 -2 0" euler="0 0 30" size="0.5 1.5 3" material="noise" {VISUAL}/>')
    model = mujoco.MjModel.from_xml_string(scene_xml(geoms, textured=True))
    with DepthCamera(model, spec) as camera:
        stereo = StereoDepth(camera, SGBMParameters())
        left, right = camera.render_stereo(Pose(0, 0, 0))
        assert left.shape == (240, 320, 3) and left.dtype == np.uint8 and not np.array_equal(left, right)
        for pose in (Pose(0, 0, 0), Pose(0, 0, 0, pitch=30.0)):
            truth, frame = camera.render(pose), stereo.render(pose)
            near = truth.valid & (truth.planar < 20)
            found = near & frame.valid
            assert found.sum() >= 0.75 * near.sum()
            assert np.median(np.abs(frame.planar[found] - truth.planar[found])) <= 0.2
            assert (truth.no_return & frame.valid).sum() <= 0.05 * max(truth.no_return.sum(), 1)
            assert (truth.no_return & frame.no_return).sum() >= 0.9 * truth.no_return.sum()
            assert (frame.no_return & ~truth.no_return).sum() <= 0.02 * (~truth.no_return).sum()
        assert truth.no_return.mean() > 0.1
    with DepthCamera(mujoco.MjModel.from_xml_string(scene_xml(geoms, textured=True, sky=False)), spec) as camera:
        assert not StereoDepth(camera).render(Pose(0, 0, 0)).no_return.any()
    assert SGBMParameters().num_disparities(320.0) == 160


def test_stereo_matching_in_the_workers_one_opencv_thread_finds_the_same_disparities():
    """The pool workers' OPENCV_FOR_THREADS_NUM (executor.WORKER_ENV) changes no disparity."""
    import cv2

    from l2s_mj.executor import WORKER_ENV

    geoms = (f'<geom type="box" pos="8 0 0" size="0.5 20 8" material="noise" {VISUAL}/>'
             f'<geom type="box" pos="4 -2 0" euler="0 0 30" size="0.5 1.5 3" material="noise" {VISUAL}/>')
    model = mujoco.MjModel.from_xml_string(scene_xml(geoms, textured=True))
    threads = cv2.getNumThreads()
    try:
        with DepthCamera(model, CameraSpec(320, 240, 90.0)) as camera:
            stereo = StereoDepth(camera, SGBMParameters())
            left, right = camera.render_stereo(Pose(0, 0, 0))
            found = []
            for count in (max(threads, 2), int(WORKER_ENV["OPENCV_FOR_THREADS_NUM"])):
                cv2.setNumThreads(count)
                found.append(stereo.disparities(left, right))
    finally:
        cv2.setNumThreads(threads)
    assert all(np.array_equal(a, b) for a, b in zip(*found)) and (found[0][0] > 0).mean() > 0.3


def test_sensor_check_on_a_small_scene(tmp_path):
    xml = tmp_path / "scene.xml"
    xml.write_text(blocks_xml())
    occupied = np.zeros((50, 50, 10), dtype=bool)
    occupied[10, 10, 0] = True
    scene = SimpleNamespace(name="blocks", xml_path=xml, voxel_size=0.4, grid_origin=np.zeros(3),
                            occupied=occupied, bounds_min=np.array([0.0, -5.0, 2.0]),
                            bounds_max=np.array([6.0, 5.0, 8.0]))
    assert pose_problems(scene, Pose(4.1, 4.1, 0.1)) and pose_problems(scene, Pose(-50, 0, 2))
    assert not pose_problems(scene, Pose(2, 0, 2))
    report = sensor_check(scene, n_poses=2, resolutions=((160, 120),), noise_levels=("none", "high"),
                          fps_frames=2)
    assert report["backend"] and report["gl_renderer"]
    assert report["depth_vs_raycast"]["max_abs_error_m"] <= 1e-3
    assert set(report["fps"]) == {"160x120"} and report["fps"]["160x120"]["ratio"] > 0
    assert abs(report["noise"]["high"]["measured_dropout"] - 0.4) < 0.02
    with pytest.raises(L2SError, match="offwidth/offheight"):
        sensor_check(scene, n_poses=1, resolutions=((1920, 1080),))
    with pytest.raises(L2SError, match="unknown level"):
        sensor_check(scene, n_poses=1, noise_levels=("loud",))
    flagged = sensor_check(scene, poses=[Pose(4.1, 4.1, 0.1)], resolutions=((160, 120),),
                           noise_levels=("none",), fps_frames=1)
    assert len(flagged["pose_problems"]) == 2


def test_sensor_is_seeded_and_reduced(blocks_model):
    from l2s_mj.sensor import Sensor

    poses = [Pose(0, 0, 3, 10), Pose(1, 0, 3, 20)]
    strided = lambda frame: frame.to_rays(2)  # noqa: E731
    with Sensor(blocks_model, SMALL, noise="medium", reduce=strided) as sensor:
        for step, pose in enumerate(poses):
            a, b, c = sensor.rays(pose, [5, step]), sensor.rays(pose.as_array(), [5, step]), sensor.rays(pose, [6, step])
            assert len(a) == 80 * 60
            assert np.array_equal(a.ranges, b.ranges, equal_nan=True)
            assert not np.array_equal(a.ranges, c.ranges, equal_nan=True)
            np.testing.assert_allclose(np.linalg.norm(a.directions, axis=1), 1.0, rtol=1e-6)
            assert 0.35 < np.isnan(a.ranges).mean() < 0.45
            assert not sensor.truth(pose).dropped.any() and 0.35 < sensor.frame(pose, 1).dropped.mean() < 0.45
    every_fourth = lambda frame: frame.to_rays(4)  # noqa: E731
    with Sensor(blocks_model, SMALL, backend="raycast", noise="stereo", reduce=every_fourth) as stereo:
        assert stereo.camera.backend == "render"
        frame = stereo.frame(poses[0], 0)
        assert frame.stereo_pair is not None and frame.stereo_pair[0].shape == (SMALL.height, SMALL.width, 3)
        rays, truth = stereo.reduce(frame), every_fourth(stereo.truth(poses[0]))
    far_or_sky = truth.no_return | (np.nan_to_num(truth.ranges, nan=np.inf) > 50.0)
    assert len(rays) == 40 * 30 and (rays.no_return & ~far_or_sky).mean() <= 0.005
    with Sensor(blocks_model, SMALL) as clean:
        assert len(clean.rays(poses[0], 0)) == SMALL.width * SMALL.height
        assert clean.frame(poses[0], 0).stereo_pair is None
    for bad in ("fog", None, ["none"]):
        with pytest.raises(L2SError, match="noise .*unknown"):
            Sensor(blocks_model, SMALL, noise=bad)


def test_a_new_noise_kind_is_one_registry_entry(blocks_model, monkeypatch):
    from l2s_mj.episode import EpisodeConfig
    from l2s_mj.sensor import NOISES, DepthNoise, Sensor

    class Halved(DepthNoise):
        backend = "raycast"

        def bind(self, camera):
            def measure(pose, rng):
                frame = camera.render(pose)
                frame.planar *= 0.5
                return frame
            return measure

    monkeypatch.setitem(NOISES, "halved", Halved())
    pose = Pose(0, 0, 3, 10)
    with Sensor(blocks_model, SMALL, noise="halved") as halved, Sensor(blocks_model, SMALL) as clean:
        assert halved.camera.backend == "raycast"
        np.testing.assert_allclose(halved.frame(pose, 0).planar, 0.5 * halved.truth(pose).planar, rtol=1e-6)
        np.testing.assert_allclose(halved.truth(pose).planar, clean.truth(pose).planar, atol=2e-3)
    assert EpisodeConfig(scene="default", utility="frontier", noise="halved").noise == "halved"
