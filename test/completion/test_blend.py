import cv2
import numpy as np

from panoimager_ros.completion.blend import blend_position, write_completed_panoramas
from panoimager_ros.core.types import CompletionResult, TargetView
from panoimager_ros.geometry.charts import ChartConfig, ChartSampling, decompose
from panoimager_ros.geometry.se3 import invert_pose, make_pose


def _smooth_pano(h=32):
    yy, xx = np.mgrid[:h, : 2 * h]
    return np.stack([128 + 100 * np.sin(2 * np.pi * xx / (2 * h)), 60 + 150 * yy / h, np.full((h, 2 * h), 90)],
                    -1).astype(np.uint8)


def test_blending_charts_of_a_panorama_reproduces_it():
    pano = _smooth_pano()
    world_from_position = make_pose(np.eye(3), [1.0, 2.0, 0.5])
    rot = np.array([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]])  # an arbitrary position frame rotation
    world_from_position[:3, :3] = rot
    views = []
    for c in decompose(pano, 0, ChartConfig(size=24)):
        world_from_cam = world_from_position @ make_pose(c.pano_from_chart, np.zeros(3))
        views.append(TargetView(cam_from_world=invert_pose(world_from_cam), K=c.K, image=c.image,
                                proxy_depth=np.zeros((24, 24), np.float32), pixel_reliability=np.ones((24, 24), np.float32),
                                omega=1.0, coverage=1.0))
    erp, wsum = blend_position(views, world_from_position, 32)
    assert erp.shape == (32, 64, 3) and erp.dtype == np.uint8 and np.all(wsum > 0)
    inner = slice(4, 28)  # pole rows carry the resampling error of the ERP itself
    assert np.abs(erp[inner].astype(float) - pano[inner]).mean() < 4.0


def test_uncovered_directions_stay_black():
    pano = _smooth_pano()
    c = decompose(pano, 0, ChartConfig(num_charts=1, sampling=ChartSampling.FIBONACCI, size=16))[0]
    v = TargetView(cam_from_world=invert_pose(make_pose(c.pano_from_chart, np.zeros(3))), K=c.K, image=c.image,
                   proxy_depth=np.zeros((16, 16), np.float32), pixel_reliability=np.ones((16, 16), np.float32),
                   omega=1.0, coverage=1.0)
    erp, wsum = blend_position([v], np.eye(4), 32)
    assert np.all(erp[wsum == 0] == 0) and (wsum > 0).mean() < 0.3


def test_write_is_atomic_and_round_trips(tmp_path):
    panos = [_smooth_pano(), _smooth_pano()[::-1].copy()]
    paths = write_completed_panoramas(CompletionResult(targets=[], completed_panoramas=panos), tmp_path / "out")
    assert [p.name for p in paths] == ["completed_pano_000.png", "completed_pano_001.png"]
    for p, ref in zip(paths, panos):
        np.testing.assert_array_equal(cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2RGB), ref)
    assert not list((tmp_path / "out").glob(".tmp_*"))
