"""The World: ray casting against known geometry, ground queries, epochs, determinism."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from geoloc.geo import GeoAnchor
from geoloc.sim.town import (
    LAYER_CURB,
    LAYER_MARKING,
    LAYER_ROAD,
    LAYER_SIDEWALK,
    Building,
    GroundClass,
    GroundFeature,
    ParkingSlots,
    RoadEdge,
    RoadGraph,
    Town,
    TownConfig,
    generate_town,
    load_town_config,
)
from geoloc.sim.world import Material, World, WorldConfig

DOWN = np.array([0.0, 0.0, -1.0])


def single_road_town(moving: float = 0.0) -> Town:
    """A 200 m town: one east-west road (y = 0, 7 m wide, 2 m sidewalks, a solid centre line, a 0.5 m wide
    marking bar across the north lane at x = 20) and one flat-roofed building north of it
    (x in [-10, 10], y in [15, 25], 12 m high). No trees, no parked cars."""
    line = np.array([[-100.0, 0.0], [100.0, 0.0]])
    edge = RoadEdge(0, 1, line, 7.0, 2, 3.5, 0.0, 2.0, False)
    ground = (
        GroundFeature(GroundClass.SIDEWALK, line, 7.0 + 2 * (0.2 + 2.0), LAYER_SIDEWALK),
        GroundFeature(GroundClass.CURB, line, 7.4, LAYER_CURB),
        GroundFeature(GroundClass.ROAD, line, 7.0, LAYER_ROAD),
        GroundFeature(GroundClass.MARKING, line, 0.15, LAYER_MARKING),
        GroundFeature(GroundClass.MARKING, np.array([[20.0, 0.5], [20.0, 3.0]]), 0.5, LAYER_MARKING),
    )
    building = Building(
        center_m=np.array([0.0, 20.0]),
        size_m=np.array([20.0, 10.0]),
        yaw_rad=0.0,
        eave_height_m=12.0,
        height_m=12.0,
        roof="flat",
        wall_rgb=np.array([0.8, 0.7, 0.6]),
        roof_rgb=np.array([0.3, 0.3, 0.3]),
        floor_height_m=3.0,
        window_w_m=1.2,
        window_h_m=1.4,
        window_spacing_m=3.0,
        shopfront=False,
    )
    cfg = dataclasses.replace(TownConfig(), size_m=200.0, parked_occupancy=0.0, moving_vehicles_per_km2=moving)
    return Town(
        seed=5,
        config=cfg,
        anchor=GeoAnchor(49.0, 8.4),
        bounds_m=(-100.0, -100.0, 100.0, 100.0),
        roads=RoadGraph(np.array([[-100.0, 0.0], [100.0, 0.0]]), (edge,)),
        ground=ground,
        buildings=(building,),
        trees=(),
        hedges=(),
        parking_slots=ParkingSlots(np.zeros((0, 2)), np.zeros(0), np.zeros(0, bool)),
    )


@pytest.fixture(scope="module")
def simple_world() -> World:
    return World.from_town(single_road_town(), "drive", 0, WorldConfig(margin_m=20.0))


@pytest.fixture(scope="module")
def town():
    return generate_town(11, dataclasses.replace(load_town_config("suburban"), size_m=400.0))


@pytest.fixture(scope="module")
def drive_world(town) -> World:
    return World.from_town(town, "drive", 1, WorldConfig(margin_m=30.0))


@pytest.fixture(scope="module")
def aerial_world(town) -> World:
    return World.from_town(town, "aerial", 1, WorldConfig(margin_m=30.0))


def cast(world, o, d, max_range=200.0, t_s=None):
    return world.raycast(np.atleast_2d(o).astype(float), np.atleast_2d(d).astype(float), max_range, t_s)


def test_ray_hits_the_building_wall_at_the_analytic_distance(simple_world):
    ys = np.array([0.0, 3.0, 7.0])
    o = np.column_stack([np.linspace(-8, 8, 3), ys, [2.0, 5.5, 9.0]])
    d = np.tile([0.0, 1.0, 0.0], (3, 1))
    h = cast(simple_world, o, d)
    np.testing.assert_allclose(h.range_m, 15.0 - ys, atol=1e-9)
    np.testing.assert_allclose(h.point_world_m[:, 1], 15.0, atol=1e-9)
    np.testing.assert_allclose(h.normal_world, np.tile([0.0, -1.0, 0.0], (3, 1)), atol=1e-6)
    assert set(h.material.tolist()) <= {Material.BUILDING_WALL, Material.WINDOW}
    # an oblique ray: distance to the plane y = 15 along the direction
    d2 = np.array([[0.3, 0.9, 0.1]]) / np.linalg.norm([0.3, 0.9, 0.1])
    h2 = cast(simple_world, [0.0, 0.0, 2.0], d2)
    assert h2.range_m[0] == pytest.approx(15.0 / d2[0, 1], abs=1e-9)
    # the roof from above, and a ray that misses everything (towards the sky)
    h3 = cast(simple_world, [[5.0, 20.0, 30.0], [0.0, 0.0, 2.0]], [DOWN, [0.0, 0.0, 1.0]])
    assert h3.range_m[0] == pytest.approx(18.0) and h3.material[0] == Material.ROOF
    np.testing.assert_allclose(h3.albedo_rgb[0], 0.3, atol=0.05)
    assert np.isinf(h3.range_m[1]) and h3.material[1] == Material.NONE
    assert np.isinf(h3.point_world_m[1]).all()


def test_facade_has_windows(simple_world):
    # scan the south facade (y = 15) on a grid: both plain wall and windows, windows darker
    u, z = np.meshgrid(np.linspace(-9.5, 9.5, 80), np.linspace(0.2, 11.8, 60))
    o = np.column_stack([u.ravel(), np.full(u.size, 5.0), z.ravel()])
    h = cast(simple_world, o, np.tile([0.0, 1.0, 0.0], (len(o), 1)))
    win = h.material == Material.WINDOW
    wall = h.material == Material.BUILDING_WALL
    assert 0.05 < win.mean() < 0.5 and wall.mean() > 0.4
    assert h.albedo_rgb[wall].mean() > h.albedo_rgb[win].mean() + 0.2
    assert h.reflectance[wall].mean() > h.reflectance[win].mean()


def test_ray_down_hits_the_ground_with_its_albedo_and_height(simple_world):
    xy = np.array([[-50.0, -2.0], [-50.0, 1.0], [30.0, 5.5], [30.0, -5.0], [0.0, 50.0], [0.0, 0.0]])
    o = np.column_stack([xy, np.full(len(xy), 3.0)])
    h = cast(simple_world, o, np.tile(DOWN, (len(xy), 1)))
    expect_z = np.array([0.0, 0.0, 0.15, 0.15, 0.0, 0.0])
    np.testing.assert_allclose(h.point_world_m[:, 2], expect_z, atol=1e-9)
    np.testing.assert_allclose(h.range_m, 3.0 - expect_z, atol=1e-9)
    np.testing.assert_allclose(h.albedo_rgb, simple_world.ground_albedo(xy), atol=1e-6)
    np.testing.assert_allclose(simple_world.surface_height_m(xy), expect_z)
    assert h.material.tolist() == [
        Material.ROAD,
        Material.ROAD,
        Material.SIDEWALK,
        Material.SIDEWALK,
        Material.GRASS,
        Material.MARKING,
    ]
    np.testing.assert_allclose(h.normal_world, np.tile([0.0, 0.0, 1.0], (len(xy), 1)))
    assert h.albedo_rgb[5].mean() > h.albedo_rgb[0].mean() + 0.4  # the marking is bright on dark asphalt
    assert h.reflectance[5] > 3 * h.reflectance[0]  # and retro-reflective for the lidar
    top = simple_world.surface_height_m(np.array([[0.0, 20.0], [50.0, 50.0]]), include_objects=True)
    np.testing.assert_allclose(top, [12.0, 0.0], atol=1e-9)


def test_curb_is_a_vertical_step(simple_world):
    # a low horizontal ray across the road hits the curb face at y = 3.5 (road half width)
    h = cast(simple_world, [10.0, 0.0, 0.07], [0.0, 1.0, 0.0])
    assert h.range_m[0] == pytest.approx(3.5, abs=0.1)
    assert h.material[0] == Material.CURB
    np.testing.assert_allclose(h.normal_world[0], [0.0, -1.0, 0.0])
    # a slanted ray that would reach z = 0 on the sidewalk meets the curb face or the raised top first
    d = np.array([0.0, 4.0, -1.73])
    d /= np.linalg.norm(d)
    h = cast(simple_world, [10.0, 0.0, 1.73], d)
    assert h.point_world_m[0, 2] > 0.0 and h.point_world_m[0, 1] < 4.0


def test_grid_traversal_agrees_with_brute_force(town, drive_world):
    """The DDA over 4 m cells, jumping over blocks the ray passes above and ground blocks without curbs, finds
    the same nearest hits as testing every primitive (one cell for all) and walking every ground cell."""
    brute = World.from_town(town, "drive", 1, WorldConfig(margin_m=30.0, grid_cell_m=1000.0))
    assert brute._grid_meta[3] == brute._grid_meta[4] == 1
    assert 0 < drive_world._raised.mean() < 0.5 and (drive_world._coarse_ztop == 0).any()
    brute._raised[:] = 1  # no block jumps on the ground
    rng = np.random.default_rng(0)
    n = 3000
    o = np.column_stack([rng.uniform(-180, 180, (n, 2)), rng.uniform(0.05, 30.0, n)])
    o[: n // 2, 2] = rng.uniform(0.05, 2.0, n // 2)  # sensors' heights and below the curb
    d = rng.normal(size=(n, 3))
    d[:, 2] *= 0.3
    d[: n // 2, 2] *= 0.1  # nearly horizontal: long walks through the ground's height band
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    h = cast(drive_world, o, d, 150.0, t_s=2.0)
    ref = cast(brute, o, d, 150.0, t_s=2.0)
    np.testing.assert_allclose(h.range_m, ref.range_m, rtol=1e-12)
    np.testing.assert_array_equal(h.material, ref.material)
    np.testing.assert_array_equal(h.normal_world, ref.normal_world)
    np.testing.assert_allclose(h.albedo_rgb, ref.albedo_rgb, atol=1e-6)
    finite = np.isfinite(h.range_m)
    assert 0.3 < finite.mean() < 1.0
    np.testing.assert_allclose(np.linalg.norm(h.point_world_m[finite] - o[finite], axis=1), h.range_m[finite])
    assert len(np.unique(h.material[finite])) >= 6


def test_raycast_is_deterministic_and_reports_many_materials(town, drive_world):
    w2 = World.from_town(town, "drive", 1, WorldConfig(margin_m=30.0))
    e = town.roads.edges[len(town.roads.edges) // 2]
    p = town.roads.lane_centreline(len(town.roads.edges) // 2)[len(e.centreline_m) // 2]
    el = np.deg2rad(np.linspace(2.0, -24.8, 32))
    az = np.linspace(-np.pi, np.pi, 600, endpoint=False)
    E, A = np.meshgrid(el, az)
    d = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], -1).reshape(-1, 3)
    o = np.broadcast_to(np.array([p[0], p[1], 1.73]), d.shape)
    h1 = drive_world.raycast(o, d, 120.0, t_s=3.0)
    h2 = w2.raycast(o, d, 120.0, t_s=3.0)
    for f in dataclasses.fields(h1):
        np.testing.assert_array_equal(getattr(h1, f.name), getattr(h2, f.name))
    assert h1.albedo_rgb.dtype == np.float32 and h1.material.dtype == np.uint8 and h1.reflectance.dtype == np.float32
    assert (h1.albedo_rgb >= 0).all() and (h1.albedo_rgb <= 1).all()
    seen = set(np.unique(h1.material).tolist())
    assert {Material.ROAD, Material.SIDEWALK, Material.GRASS} <= seen and len(seen) >= 6
    np.testing.assert_array_equal(drive_world.ground_cls, w2.ground_cls)


def test_moving_vehicles_follow_time(town):
    world = World.from_town(town, "drive", 1, WorldConfig(margin_m=30.0))
    mv = world.moving
    assert len(mv.s0_m) > 0
    xy0, _ = mv.poses_at(10.0)
    xy1, _ = mv.poses_at(11.0)
    step = np.linalg.norm(xy1 - xy0, axis=1)
    np.testing.assert_allclose(np.median(step / mv.speed_mps), 1.0, atol=0.05)
    # rays down onto the moving cars at t = 10 s hit them (where no tree covers them) and only at that time
    o = np.column_stack([xy0, np.full(len(xy0), 30.0)])
    down = np.tile(DOWN, (len(o), 1))
    static = world.raycast(o, down, 100.0, t_s=None)
    open_sky = np.isin(static.material, [Material.ROAD, Material.MARKING])
    assert open_sky.sum() >= 3
    at = world.raycast(o, down, 100.0, t_s=10.0)
    later = world.raycast(o, down, 100.0, t_s=20.0)
    car = (Material.VEHICLE, Material.VEHICLE_WINDOW)
    assert np.isin(at.material[open_sky], car).all()
    assert (at.point_world_m[open_sky, 2] > 1.0).all()
    assert np.isin(later.material[open_sky], car).mean() < 0.5
    # the ego path keeps the traffic out of the simulated vehicle
    k = int(np.flatnonzero(open_sky)[0])
    world.set_ego_path(np.array([0.0, 100.0]), np.tile(xy0[k], (2, 1)), clearance_m=3.0)
    gone = world.raycast(o[k : k + 1], down[:1], 100.0, t_s=10.0)
    assert gone.material[0] not in car
    with pytest.raises(ValueError, match="set_ego_path"):
        world.set_ego_path(np.array([1.0, 0.0]), np.zeros((2, 2)))


def test_aerial_epoch_differs_from_drive(drive_world, aerial_world):
    assert drive_world.season == "summer" and aerial_world.season != "summer"
    pd, pa = drive_world.parked, aerial_world.parked
    assert len(pd.yaw_rad) > 10 and len(pa.yaw_rad) > 10
    # different cars in the parking slots: few cars stand in the same place with the same paint
    same = 0
    for k in range(len(pa.yaw_rad)):
        dist = np.linalg.norm(pd.xy_m - pa.xy_m[k], axis=1)
        j = int(np.argmin(dist))
        same += dist[j] < 0.5 and np.allclose(pd.rgb[j], pa.rgb[k], atol=0.02)
    assert same < 0.2 * len(pa.yaw_rad)
    xy_d, _ = drive_world.moving.poses_at(0.0)
    xy_a, _ = aerial_world.moving.poses_at(aerial_world.snapshot_t_s)
    assert not np.allclose(xy_d[: min(len(xy_d), len(xy_a))], xy_a[: min(len(xy_d), len(xy_a))])
    # vegetation colour differs, the layout does not
    np.testing.assert_array_equal(drive_world.ground_cls, aerial_world.ground_cls)
    grass = np.column_stack([np.linspace(-150, 150, 400), np.linspace(-150, 150, 400)[::-1]])
    g = drive_world.ground_class(grass) == GroundClass.GRASS
    diff = np.abs(drive_world.ground_albedo(grass)[g] - aerial_world.ground_albedo(grass)[g]).mean()
    assert diff > 0.02
    assert not np.allclose(drive_world.sun_dir_world, aerial_world.sun_dir_world)
    # the asphalt's texture is not shared: brightness along a lane is uncorrelated between the epochs
    lane = drive_world.town.roads.lane_centreline(0)
    s = np.linspace(0.0, 1.0, 2000)
    pts = np.column_stack([np.interp(s, np.linspace(0, 1, len(lane)), lane[:, k]) for k in (0, 1)])
    on_road = drive_world.ground_class(pts) == GroundClass.ROAD
    assert on_road.sum() > 1000
    b_drive = drive_world.ground_albedo(pts[on_road]).mean(axis=1)
    b_aerial = aerial_world.ground_albedo(pts[on_road]).mean(axis=1)
    assert abs(np.corrcoef(b_drive, b_aerial)[0, 1]) < 0.3
    with pytest.raises(ValueError, match="epoch"):
        World.from_town(drive_world.town, "night")


def test_raycast_rejects_bad_shapes(simple_world):
    with pytest.raises(ValueError, match="raycast"):
        simple_world.raycast(np.zeros((3, 3)), np.zeros((2, 3)), 10.0)


def test_poles_and_roof_structures_are_solid():
    t = single_road_town()
    roof_box = np.array([[4.0, 1.0, 2.0, 2.0, 12.0, 14.0]])  # 2 m x 2 m, 2 m high, at (4, 21) on the roof
    b = dataclasses.replace(t.buildings[0], roof_boxes_m=roof_box)
    t = dataclasses.replace(t, buildings=(b,), poles_m=np.array([[30.0, 4.5, 0.1, 8.0]]))
    w = World.from_town(t, "drive", 0, WorldConfig(margin_m=20.0))
    h = cast(w, [[30.0, 0.0, 2.0], [30.0, 0.0, 8.5], [4.0, 21.0, 30.0], [7.0, 21.0, 30.0]],
             [[0.0, 1.0, 0.0], [0.0, 1.0, 0.0], DOWN, DOWN])  # fmt: skip
    assert h.range_m[0] == pytest.approx(4.4, abs=1e-9) and h.material[0] == Material.POLE
    np.testing.assert_allclose(h.normal_world[0], [0.0, -1.0, 0.0], atol=1e-6)
    assert h.material[1] == Material.NONE  # above the pole
    assert h.point_world_m[2, 2] == pytest.approx(14.0) and h.point_world_m[3, 2] == pytest.approx(12.0)


def test_gabled_roof_height_follows_the_slope():
    t = single_road_town()
    b = dataclasses.replace(t.buildings[0], roof="gabled", eave_height_m=6.0, height_m=10.0)
    w = World.from_town(dataclasses.replace(t, buildings=(b,)), "drive", 0, WorldConfig(margin_m=20.0))
    # ridge along x at y = 20; half width 5 m; the roof drops 4 m over 5 m
    ys = np.array([20.0, 22.5, 17.0, 24.9])
    top = w.surface_height_m(np.column_stack([np.zeros(4), ys]), include_objects=True)
    np.testing.assert_allclose(top, 10.0 - 4.0 * np.abs(ys - 20.0) / 5.0, atol=1e-6)
    h = cast(w, [[0.0, 22.5, 20.0]], DOWN)
    n = h.normal_world[0]
    assert h.material[0] == Material.ROOF
    assert n[1] > 0.5 and n[2] > 0.5 and math.isclose(np.linalg.norm(n), 1.0, abs_tol=1e-5)


def test_the_kernel_cache_is_dropped_when_any_source_of_the_package_changes(tmp_path):
    """numba checks only a kernel's own file: an edit of a kernel another file's kernel calls must clear the
    cache (geoloc.sim.raycast._drop_stale_kernel_cache)."""
    from geoloc.sim.raycast import _drop_stale_kernel_cache

    (tmp_path / "a.py").write_text("x = 1\n")
    (tmp_path / "b.py").write_text("y = 2\n")
    cache = tmp_path / "__pycache__"
    cache.mkdir()
    (cache / "b.f-1.py311.nbi").write_bytes(b"index")
    _drop_stale_kernel_cache(tmp_path)  # no stamp yet: dropped, stamped
    assert not list(cache.glob("*.nbi")) and (cache / "kernels.sha256").is_file()
    (cache / "b.f-1.py311.nbi").write_bytes(b"index")
    (cache / "b.f-1.py311.0.nbc").write_bytes(b"code")
    _drop_stale_kernel_cache(tmp_path)  # nothing changed: kept
    assert len(list(cache.glob("*.nb?"))) == 2
    (tmp_path / "a.py").write_text("x = 3\n")  # another file than the cached kernel's
    _drop_stale_kernel_cache(tmp_path)
    assert not list(cache.glob("*.nb?"))
