"""Planning targets on a hand-built two-frame replay: vehicle-only occupancy, drivable union."""

import numpy as np

from map_sim.dair.reader import Box, Frame, HdMap, SpdReplays
from map_sim.dair.targets import drivable_raster, planning_targets


def _frame(fid, x, boxes, t):
    pose = np.eye(4)
    pose[0, 3] = x
    return Frame(f"{fid:06d}", "0000", t, pose, tuple(boxes), "m")


def _square(x0, y0, x1, y1):
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], float)


def _replays(boxes):
    hd = HdMap("m", ("l",), (np.array([[-50.0, 0.0], [50.0, 0.0]]),), (10.0,), ((),),
               (_square(-50, -2, 0, 2),), (_square(0, -2, 10, 2),), (_square(10, -2, 12, 2),), ())
    frames = [_frame(0, 0.0, [], 0.0), _frame(5, 5.0, boxes, 0.5)]
    return SpdReplays(None, {"0000": frames}, {"0000": [0, 1]}, {"m": hd})


def test_only_vehicle_classes_occupy():
    car = Box("Car", "1", 10.0, 0.0, 0.0, 4.0, 2.0)
    walker = Box("Pedestrian", "2", -10.0, 0.0, 0.0, 4.0, 2.0)
    cone = Box("TrafficCone", "3", 0.0, 10.0, 0.0, 4.0, 2.0)
    _, targets = planning_targets(_replays([car, walker, cone]))
    occ = targets.occupancy[0, 0]  # sample 0, step 1 = frame 5 (5 m ahead), in LiDAR(0)
    assert occ[100, 130]  # the car at x = 15 m: col round((15 + 50) / 0.5) = 130
    assert not occ[100, 110] and not occ[120, 110]  # pedestrian (x = -5) and cone (y = 10) ignored
    assert targets.occupancy[0, 1:].all()  # no sample s+2 …: those steps are skipped
    assert targets.gt[0, 0].tolist() == [5.0, 0.0] and targets.mask[0].tolist() == [1] + [0] * 9


def test_drivable_is_lanes_junctions_and_crosswalks():
    replays = _replays([])
    grid = drivable_raster(replays, replays.frames["0000"][0])
    col = lambda x: int(round((x + 51.2) / 0.512))  # noqa: E731
    assert grid[100, col(-20)] and grid[100, col(5)] and grid[100, col(11)]  # lane, junction, crosswalk
    assert not grid[100, col(20)] and not grid[120, col(-20)]
